"""hil vm -- COMMAND...: run a command inside a throwaway VM that has real vcan.

For containers and CI runners whose kernel has no SocketCAN.  The VM is
virtme-ng (vng) booting a distribution kernel under qemu, sharing this file
system (the current folder writable), with vcan0 (and any interface named by
--vcan) up.  Returns the command's exit status.

vng comes with the package's extra "vm": pip install 'hil-suspension[vm]', or
from a source folder pip install -e '.[vm]'; the other prerequisites below are
Debian packages.

hil vm --check checks the prerequisites below and prints one line per missing
one with its install line (exit status 2), or ok with what it found.
hil vm --missing apt (or pip) prints just the Debian packages (or pip
requirements) that are missing, one a line, nothing when all are present, for
scripts: apt-get install $(hil vm --missing apt).  --scope vcan narrows both to
what the project's vcan tests need on a kernel that has vcan itself
(can-utils); the default, --scope vm, is everything hil vm needs.

Under software emulation (the default, --kvm to try hardware virtualisation)
the guest runs Python about 10x and numpy about 20x slower than the host, with
millisecond timing noise: timing figures measured there describe that guest
only.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from hil_suspension.bench import vm


@contextmanager
def missing_on_stderr() -> Iterator[None]:
    """Print one line per missing prerequisite (with its install line) on stderr before the
    error line, when what runs inside raises vm.PrerequisitesMissing."""
    try:
        yield
    except vm.PrerequisitesMissing as exc:
        for line in exc.lines:
            print(line, file=sys.stderr)
        raise


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("vm", help="run a command in a throwaway VM with real vcan (virtme-ng + qemu)",
                       description=__doc__ + "\n" + vm.prerequisites_help(),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vcan", action="append", metavar="NAME", help="vcan interface to create (repeatable; default vcan0)")
    p.add_argument("--cpus", type=int, default=2, help="virtual CPUs of the VM (default 2)")
    p.add_argument("--memory", default="2G", help="memory of the VM, as qemu takes it: 2G, 512M (default 2G)")
    p.add_argument("--kvm", action="store_true", help="use hardware virtualisation (default: software emulation)")
    p.add_argument("--kernel", default=None, help="kernel image (default: newest /boot/vmlinuz-* with vcan)")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--check", action="store_true",
                      help="only check the prerequisites: ok with what was found, or one line per missing one "
                           "with its install line and exit status 2")
    what.add_argument("--missing", choices=["apt", "pip"], default=None,
                      help="print the missing Debian packages (apt) or pip requirements (pip), one a line")
    p.add_argument("--scope", choices=list(vm.SCOPES), default=None,
                   help="with --check or --missing: vcan (what the project's vcan tests need on a kernel with vcan) "
                        "or vm (everything hil vm needs; the default)")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...]")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    scope = args.scope or "vm"
    if args.check or args.missing:
        if command:
            raise vm.VmError("--check and --missing take no command")
        system = vm.this_machine()
        if args.missing:
            for name in vm.missing_packages(vm.check(scope, args.kernel, system), args.missing):
                print(name)
            return 0
        with missing_on_stderr():
            statuses = vm.require(scope, args.kernel, system)
        print(f"ok: {len(statuses)} of {len(statuses)} prerequisites of {vm.SCOPE_TEXT[scope]} present")
        for s in statuses:
            print(f"  {s.prerequisite.name}: {s.detail}")
        return 0
    if args.scope:
        raise vm.VmError("--scope goes with --check or --missing")
    if not command:
        raise vm.VmError("no command given; usage: hil vm -- COMMAND [ARGS...]")
    with missing_on_stderr():
        return vm.run_in_vm(command, args.vcan or ["vcan0"], args.cpus, args.memory, args.kvm, args.kernel)
