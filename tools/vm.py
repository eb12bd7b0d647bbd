"""``hil vm -- COMMAND...``: run a command inside a throwaway VM that has real vcan.

For containers and CI runners whose kernel has no SocketCAN.  The VM is
virtme-ng (``vng``) booting a distribution kernel under qemu, sharing this file
system (the current project folder writable), with ``vcan0`` (and any interface
named by ``--vcan``) up.  Returns the command's exit status.

Prerequisites (checked, with the install line for what is missing):
``qemu-system-x86_64`` (Debian ``qemu-system-x86``), a kernel image
``/boot/vmlinuz-*`` with its ``/lib/modules/<version>`` tree holding ``vcan.ko``
(Debian ``linux-image-amd64``), and ``vng`` (PyPI ``virtme-ng``).

Under software emulation (the default, ``--kvm`` to try hardware
virtualisation) the guest runs Python about 10x and numpy about 20x slower than
the host, with millisecond timing noise: timing figures measured there describe
that guest only.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

from dbc.errors import HilError


class VmError(HilError, OSError):
    """A prerequisite of the VM is missing or the VM could not start."""


def find_kernel(explicit: str | None = None) -> tuple[Path, str]:
    """The kernel image and its version (newest ``/boot/vmlinuz-*`` with vcan.ko)."""
    if explicit:
        path = Path(explicit)
        if not path.is_file():
            raise VmError(f"kernel image {explicit} not found")
        candidates = [path]
    else:
        candidates = sorted(Path("/boot").glob("vmlinuz-*"), key=lambda p: _version_key(p.name), reverse=True)
    for image in candidates:
        version = image.name.removeprefix("vmlinuz-")
        mods = Path("/lib/modules") / version
        if any(mods.glob("kernel/drivers/net/can/vcan.ko*")):
            return image, version
    raise VmError("no kernel image with the vcan module found in /boot; install one with: "
                  "apt-get install -y --no-install-recommends linux-image-amd64")


def _version_key(name: str) -> list[int]:
    return [int(x) for x in re.findall(r"\d+", name)]


def find_vng() -> str:
    for candidate in (shutil.which("vng"), str(Path(sys.executable).with_name("vng"))):
        if candidate and Path(candidate).is_file():
            return candidate
    raise VmError(f"virtme-ng (vng) not found; install it with: {sys.executable} -m pip install virtme-ng")


def check_prerequisites(kernel: str | None = None) -> tuple[str, Path]:
    """Everything the VM needs, or one VmError naming what is missing and how to install it."""
    if shutil.which("qemu-system-x86_64") is None:
        raise VmError("qemu-system-x86_64 not found; install it with: "
                      "apt-get install -y --no-install-recommends qemu-system-x86")
    image, _ = find_kernel(kernel)
    return find_vng(), image


def guest_script(command: list[str], interfaces: list[str], cwd: Path) -> str:
    lines = ["#!/bin/sh", "set -e", "modprobe vcan"]
    for name in interfaces:
        lines += [f"ip link add dev {shlex.quote(name)} type vcan", f"ip link set up {shlex.quote(name)}"]
    lines += [f"cd {shlex.quote(str(cwd))}", "set +e", shlex.join(command), "exit $?"]
    return "\n".join(lines) + "\n"


def run_in_vm(command: list[str], interfaces: list[str], cpus: int = 2, memory: str = "2G",
              kvm: bool = False, kernel: str | None = None, workdir: Path | None = None) -> int:
    vng, image = check_prerequisites(kernel)
    cwd = Path.cwd()
    rw = (workdir or cwd).resolve()
    scratch = rw / "out" / "vm"
    scratch.mkdir(parents=True, exist_ok=True)
    script = scratch / f"guest-{uuid.uuid4().hex[:8]}.sh"
    script.write_text(guest_script(command, interfaces, cwd))
    script.chmod(0o755)
    argv = [vng, "--run", str(image), "--cpus", str(cpus), "--memory", memory, "--user", "root",
            "--rwdir", str(rw), "--exec", str(script)]
    if not kvm:
        argv.insert(1, "--disable-kvm")
    env = dict(os.environ)
    env["PATH"] = f"{Path(vng).parent}{os.pathsep}{env.get('PATH', '')}"  # vng runs virtme-run from PATH
    try:
        return subprocess.run(argv, env=env).returncode
    finally:
        script.unlink(missing_ok=True)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("vm", help="run a command in a throwaway VM with real vcan (virtme-ng + qemu)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vcan", action="append", metavar="NAME", help="vcan interface to create (repeatable; default vcan0)")
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--memory", default="2G")
    p.add_argument("--kvm", action="store_true", help="use hardware virtualisation (default: software emulation)")
    p.add_argument("--kernel", default=None, help="kernel image (default: newest /boot/vmlinuz-* with vcan)")
    p.add_argument("--check", action="store_true", help="only check the prerequisites")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...]")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if args.check:
        vng, image = check_prerequisites(args.kernel)
        print(f"ok: {vng}, qemu-system-x86_64, kernel {image}")
        return 0
    if not command:
        raise VmError("no command given; usage: hil vm -- COMMAND [ARGS...]")
    return run_in_vm(command, args.vcan or ["vcan0"], args.cpus, args.memory, args.kvm, args.kernel)
