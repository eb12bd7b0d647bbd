"""The house: one installed top-level package, layers that import downwards only, no import cycle,
no library module that imports the command line, no module over 600 lines, and no way to import a
module twice under two names from the repository root."""

from __future__ import annotations

import ast
import subprocess
import sys
import zipfile
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = "hil_suspension"

#: repository folder -> the package it is installed as (pyproject's package-dir)
MAPPED = {"dbc": "dbc", "plant": "plant", "ecu": "ecu", "runtime": "runtime", "tools": "cli"}

#: each layer and the layers it may import (besides itself)
LAYERS = {
    "dbc": set(),
    "runtime": {"dbc"},
    "plant": {"dbc", "runtime"},
    "ecu": {"dbc", "runtime"},
    "canlog": {"dbc", "runtime"},
    "sim": {"dbc", "runtime", "plant", "ecu"},
    "bench": {"dbc", "runtime", "plant", "ecu", "sim", "canlog"},
    "benchmarks": {"dbc", "runtime", "plant", "ecu", "sim", "canlog", "bench"},
    "campaign": {"dbc", "runtime", "plant", "ecu", "sim", "canlog", "bench"},
    "cli": {"dbc", "runtime", "plant", "ecu", "sim", "canlog", "bench", "benchmarks", "campaign", ""},
    "": {"bench", "sim", "canlog", "dbc", "runtime"},  # hil_suspension/__init__.py: the public API
}


def package_files() -> dict[str, Path]:
    """Every module of the distribution by its import name."""
    files: dict[str, Path] = {}
    for path in (ROOT / PKG).rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        files[".".join(rel.parts).removesuffix(".__init__")] = path
    for folder, name in MAPPED.items():
        for path in (ROOT / folder).rglob("*.py"):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            files[".".join((PKG, name, *rel.parts)).removesuffix(".__init__")] = path
    return files


FILES = package_files()


def _resolve(module: str, node: ast.ImportFrom) -> list[str]:
    base = module if FILES[module].name == "__init__.py" else module.rpartition(".")[0]
    for _ in range(node.level - 1):
        base = base.rpartition(".")[0]
    target = (f"{base}.{node.module}" if node.module else base) if node.level else node.module
    found = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in FILES]
    return found or [target]


def imports(module: str) -> set[str]:
    """Our modules that ``module`` imports anywhere (also inside functions)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(FILES[module].read_text(), str(FILES[module]))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = _resolve(module, node)
        else:
            continue
        out.update(n for n in names if n == PKG or n.startswith(PKG + "."))
    return out


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_import_goes_down_the_layers():
    bad = [(m, i) for m in FILES for i in imports(m)
           if layer(i) != layer(m) and layer(i) not in LAYERS[layer(m)] and i != PKG]
    assert not bad


def test_no_library_module_imports_the_command_line():
    assert not [(m, i) for m in FILES if layer(m) != "cli" for i in imports(m) if layer(i) == "cli"]


def test_no_import_cycle():
    graph = {m: {i for i in imports(m) if i in FILES and i != m} for m in FILES}
    # a package imports its own submodules by design (re-exports); a submodule importing its
    # package's __init__ back is the cycle that matters, so edges into a package's own parent stay
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles


def test_no_module_over_600_lines():
    long = {m: n for m, p in FILES.items() if (n := len(p.read_text().splitlines())) > 600}
    assert not long


def test_the_ecu_never_imports_the_plant_and_the_plant_never_the_ecu():
    for side, other in (("ecu", "plant"), ("plant", "ecu")):
        for m in FILES:
            if layer(m) == side:
                assert not [i for i in imports(m) if layer(i) == other], m
        code = (f"import sys, {PKG}.{side}.node, {PKG}.{side}.__main__; "
                f"bad = sorted(m for m in sys.modules if m.startswith(('{PKG}.{other}', '{PKG}.cli', '{PKG}.bench'))); "
                "assert not bad, bad")
        proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("folder", sorted(MAPPED))
def test_a_folder_cannot_be_imported_by_its_own_name_from_the_repository_root(folder):
    proc = subprocess.run([sys.executable, "-c", f"import {folder}"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert f"import {PKG}.{MAPPED[folder]}, not {folder}" in proc.stderr


def test_the_wheel_installs_one_top_level_package(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(tmp_path), str(ROOT)], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("hil_suspension-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {PKG}
    for folder, name in MAPPED.items():
        assert f"{PKG}/{name}/__init__.py" in names
    assert f"{PKG}/dbc/suspension.dbc" in names
    assert f"{PKG}/bench/scenarios/paper-iwm-groundhook.toml" in names
    assert not any("/tests/" in n or n.startswith("tests/") for n in names)
    (entry_points,) = [n for n in names if n.endswith("entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert f"hil = {PKG}.bench.pytest_plugin" in text and f"hil = {PKG}.cli:main" in text
    modules = {n[:-3].replace("/", ".").removesuffix(".__init__") for n in names if n.endswith(".py")}
    assert modules == set(FILES)  # the wheel holds exactly the modules these tests walk


#: the duplicate-code reports pylint may give, each explained: the ECU's own copy of the half car's
#: state layout (ecu.nominal) mirrors the plant's (plant.model) because the ECU never imports the
#: plant; its estimator is built on its nominal model, not on the plant's exact one
EXPLAINED_DUPLICATES = [("ecu.nominal", "plant.model")]


def test_pylint_finds_at_most_the_explained_duplicates():
    pytest.importorskip("pylint")
    proc = subprocess.run(
        [sys.executable, "-m", "pylint", "--disable=all", "--enable=duplicate-code", "--min-similarity-lines=6",
         "--score=n", PKG, *MAPPED], cwd=ROOT, capture_output=True, text=True, timeout=300)
    reports = []
    for block in proc.stdout.split("Similar lines in ")[1:]:
        reports.append(tuple(sorted(line[2:].split(":")[0] for line in block.splitlines() if line.startswith("=="))))
    assert len(reports) <= 3
    assert sorted(reports) == sorted(tuple(sorted(pair)) for pair in EXPLAINED_DUPLICATES), proc.stdout
