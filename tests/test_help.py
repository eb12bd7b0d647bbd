"""Every ``--help`` the ``hil`` command has, run as a user runs it (a subprocess, its real output):
plain text for users, no Sphinx/reST markup and no notes meant for the project's developers."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hil_suspension.cli import NODES, SUBCOMMANDS, build_parser

HIL = Path(sys.executable).with_name("hil")

#: reST roles and literals, and `text`_ links
MARKUP = re.compile(r"``|:(func|class|data|mod|meth|attr|exc|ref|obj|py:\w+):`|`[^`\n]+`_")
#: notes for whoever changes the code, not for whoever runs it
DEVELOPER = re.compile(r"Adding a benchmark is|one dict entry|this module|docstring|FakeClock|monkeypatch|"
                       r"unit tests? (never|run)|tests/run\.sh|\.py\b", re.IGNORECASE)

#: help texts of other engineers' files known to fail, with the offending text (fixed after the merge)
KNOWN_BAD: dict[str, str] = {}


def _commands() -> list[tuple[str, ...]]:
    """``()`` (hil itself), every subcommand, and every sub-subcommand (hil bench NAME, hil keys new)."""
    out: list[tuple[str, ...]] = [()]
    for name in SUBCOMMANDS:
        out.append((name,))
        if name in NODES:
            continue  # the node's own parser; it has no subcommands
        sub = next(a for a in build_parser(name)._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
        for action in sub._actions:
            if isinstance(action, argparse._SubParsersAction):
                out += [(name, choice) for choice in action.choices]
    return out


COMMANDS = _commands()


#: one Python process imports the ``hil`` command once and forks a child per command; each child runs
#: what the ``hil`` script runs (``sys.exit(main())`` with its own ``sys.argv``), its stdout and stderr
#: being real file descriptors redirected to files, so the text is the real output of a fresh process
#: without paying the imports ~40 times (test_hil_script_itself_prints_the_same_help runs the installed script)
FORKING_RUNNER = r"""
import importlib, json, os, sys
from hil_suspension.cli import NODES, build_parser, main
build_parser()  # imports every subcommand's module here, once (a fork server's preload)
for module, _ in NODES.values():
    importlib.import_module(module)
out_dir, commands = sys.argv[1], json.loads(sys.argv[2])
status = []
for i, cmd in enumerate(commands):
    pid = os.fork()
    if pid == 0:
        for fd, name in ((1, "out"), (2, "err")):
            os.dup2(os.open(os.path.join(out_dir, f"{i}.{name}"), os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
        sys.argv = ["hil", *cmd, "--help"]
        try:
            code = main()
        except SystemExit as exc:
            code = exc.code
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code if isinstance(code, int) else 1)
    status.append(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]))
print(json.dumps(status))
"""


@pytest.fixture(scope="module")
def helps(tmp_path_factory) -> dict[tuple[str, ...], subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("helps")
    runner = subprocess.run([sys.executable, "-c", FORKING_RUNNER, str(out), json.dumps(COMMANDS)],
                            capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert runner.returncode == 0, runner.stderr
    status = json.loads(runner.stdout)
    return {cmd: subprocess.CompletedProcess(["hil", *cmd, "--help"], code, (out / f"{i}.out").read_text(),
                                             (out / f"{i}.err").read_text())
            for i, (cmd, code) in enumerate(zip(COMMANDS, status, strict=True))}


def test_hil_script_itself_prints_the_same_help(helps):
    """The installed ``hil`` script, as a user runs it, prints what the forked ``main()`` printed
    (``hil --help`` builds every subcommand's parser, so it covers them all)."""
    real = subprocess.run([str(HIL), "--help"], capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert (real.returncode, real.stdout, real.stderr) == (helps[()].returncode, helps[()].stdout, helps[()].stderr)


def test_the_list_is_complete():
    names = {c for c in COMMANDS}
    assert {(n,) for n in SUBCOMMANDS} <= names
    assert {("bench", "offline"), ("bench", "latency"), ("keys", "new"), ("plant",), ("ecu",)} <= names


@pytest.mark.parametrize("cmd", [pytest.param(c, id=" ".join(("hil", *c)),
                                              marks=[pytest.mark.xfail(strict=True, reason=KNOWN_BAD[" ".join(c)])]
                                              if " ".join(c) in KNOWN_BAD else [])
                                 for c in COMMANDS])
def test_help_is_plain_text_for_users(cmd, helps):
    result = helps[cmd]
    assert result.returncode == 0 and result.stderr == "", (result.returncode, result.stderr)
    text = result.stdout
    assert text.startswith("usage: hil"), text[:200]
    for pattern in (MARKUP, DEVELOPER):
        found = pattern.search(text)
        line = text[text.rfind("\n", 0, found.start()) + 1:text.find("\n", found.end())] if found else ""
        assert found is None, f"{' '.join(('hil', *cmd))} --help: {found.group(0)!r} in: {line.strip()}"


def test_every_subcommand_has_a_one_line_summary_in_hil_help(helps):
    text = helps[()].stdout
    for name in SUBCOMMANDS:
        summary = re.search(rf"^    {name}\s+(\S.*)$", text, re.MULTILINE)
        assert summary, f"hil --help lists no summary for {name}"


def test_the_node_help_says_what_the_node_is(helps):
    for name in NODES:
        text = helps[(name,)].stdout
        assert f"hil {name}: this node of the loop alone on a CAN bus" in " ".join(text.split())


def test_the_patterns_catch_what_they_are_for():
    for bad in ("see ``x``", ":func:`make_law`", "the `DBC`_ file", ":class:`~a.B`"):
        assert MARKUP.search(bad), bad
    for bad in ("Adding a benchmark is one dict entry", "see plant/faults.py", "what tests/run.sh installs"):
        assert DEVELOPER.search(bad), bad
    assert not MARKUP.search("hil run --law package.module:Name") and not DEVELOPER.search("a .log or .blf file")
