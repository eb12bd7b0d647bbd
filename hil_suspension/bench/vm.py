"""Running a command inside a throwaway VM that has real vcan (the library of ``hil vm``).

For containers and CI runners whose kernel has no SocketCAN. The VM is virtme-ng (vng) booting
a distribution kernel under qemu, sharing this file system (one folder writable), with the vcan
interfaces asked for up. :data:`PREREQUISITES` is the one list of what that needs, how each
thing is checked (on a :class:`System`, which a test can fake) and installed; :func:`check`
and :func:`require` check it; :func:`run_in_vm` runs a command in the VM and
:func:`run_hil_in_vm` runs this environment's ``hil`` there.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import struct
import subprocess
import sys
import textwrap
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from hil_suspension.dbc.errors import HilError
from hil_suspension.runtime.vcan import CANFD_MTU


class VmError(HilError, OSError):
    """A prerequisite of the VM is missing or the VM could not start."""


class PrerequisitesMissing(VmError):
    """Some prerequisites are missing: the message installs them all; ``lines`` has one line per
    missing one with its own install line (what ``hil vm --check`` prints before the error)."""

    def __init__(self, message: str, lines: list[str]) -> None:
        super().__init__(message)
        self.lines = lines


class Missing(Exception):
    """Raised by a prerequisite's check: what was looked for and not found."""


# --- the machine the checks look at ------------------------------------------------------------------

Runner = Callable[[list[str]], "tuple[int, str] | None"]


def _run_capture(argv: list[str]) -> tuple[int, str] | None:
    """Exit status and standard output of ``argv``, or None when it cannot be started."""
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    except OSError:
        return None
    return proc.returncode, proc.stdout


class System:
    """The machine the prerequisites are checked on: a root directory, a PATH, the Python whose
    pip installs virtme-ng, and a way to run a program (for file -L).

    Every check goes through these methods, with paths as the machine sees them ("/boot/..."),
    so a test can give a fake root directory (and a fake runner) instead of this machine.
    """

    def __init__(self, root: str | Path = "/", path: str | None = None, python: str | None = None,
                 run: Runner | None = None) -> None:
        self.root = Path(root)
        self.python = python or sys.executable
        if path is None:
            # vng is started with its own folder first on PATH (run_in_vm), and finds qemu, busybox,
            # file and modprobe on that PATH: look where it looks
            path = os.pathsep.join([str(Path(self.python).parent), os.environ.get("PATH", os.defpath)])
        self.path = path
        self._run = run or _run_capture

    def at(self, path: str | Path) -> Path:
        """Where a path of the machine is under the root."""
        return self.root / str(path).lstrip("/")

    def is_file(self, path: str | Path) -> bool:
        return self.at(path).is_file()

    def which(self, name: str) -> str | None:
        """Like shutil.which on this system's PATH: the first executable file of that name."""
        for folder in self.path.split(os.pathsep):
            if not folder:
                continue
            candidate = os.path.join(folder, name)
            real = self.at(candidate)
            if real.is_file() and os.access(real, os.X_OK):
                return candidate
        return None

    def glob(self, pattern: str) -> list[str]:
        """Paths (as the machine sees them) matching an absolute glob pattern."""
        return sorted("/" + str(p.relative_to(self.root)) for p in self.root.glob(pattern.lstrip("/")))

    def run(self, argv: list[str]) -> tuple[int, str] | None:
        return self._run(argv)

    def read_head(self, path: str, size: int = 1 << 16) -> bytes:
        with open(self.at(path).resolve(), "rb") as f:
            return f.read(size)


def this_machine() -> System:
    """The System the hil vm command checks (tests replace it)."""
    return System()


# --- how the individual things are found --------------------------------------------------------------

#: virtme.util.find_binary's folders: product(["usr/local", "usr", ""], ["bin", "sbin"])
_VIRTME_DIRS = ["/usr/local/bin", "/usr/local/sbin", "/usr/bin", "/usr/sbin", "/bin", "/sbin"]
#: virtme.mkinitramfs.find_busybox's names, in its order
BUSYBOX_NAMES = ["busybox-static", "busybox.static", "busybox"]
VCAN_MODULE = "kernel/drivers/net/can/vcan.ko*"
CAN_UTILS = ["candump", "cansend", "cangen", "canplayer", "canbusload"]


def find_binary(system: System, names: list[str]) -> str | None:
    """virtme.util.find_binary(names, root="/", use_path=True): for each name in turn, PATH first,
    then /usr/local/bin, /usr/local/sbin, /usr/bin, /usr/sbin, /bin, /sbin (any file, as os.path.isfile)."""
    for name in names:
        found = system.which(name)
        if found is not None:
            return found
        for folder in _VIRTME_DIRS:
            candidate = f"{folder}/{name}"
            if system.is_file(candidate):
                return candidate
    return None


def find_busybox(system: System) -> str | None:
    """The busybox virtme-ng puts into its initramfs (virtme.mkinitramfs.find_busybox)."""
    return find_binary(system, BUSYBOX_NAMES)


def elf_interpreter(head: bytes) -> bool | None:
    """Whether an ELF file (its first bytes) asks for a program interpreter (PT_INTERP), that is,
    is dynamically linked; None when it is not ELF or its program headers are not in ``head``."""
    if head[:4] != b"\x7fELF" or len(head) < 64 or head[4] not in (1, 2) or head[5] not in (1, 2):
        return None
    end = "<" if head[5] == 1 else ">"
    if head[4] == 2:  # 64-bit
        (phoff,) = struct.unpack_from(end + "Q", head, 0x20)
        phentsize, phnum = struct.unpack_from(end + "HH", head, 0x36)
    else:
        (phoff,) = struct.unpack_from(end + "I", head, 0x1C)
        phentsize, phnum = struct.unpack_from(end + "HH", head, 0x2A)
    if phentsize < 4 or phoff + phnum * phentsize > len(head):
        return None
    return any(struct.unpack_from(end + "I", head, phoff + i * phentsize)[0] == 3 for i in range(phnum))


def busybox_linkage(system: System, path: str) -> tuple[bool, str]:
    """Whether virtme-ng takes this busybox as statically linked, and how that was decided.

    virtme-ng (virtme.commands.run.is_statically_linked) runs ``file -L PATH`` and accepts the
    binary when the output says "statically linked" or "static-pie linked"; a failing file counts
    as not static.  Without file(1) (itself a missing prerequisite then) the ELF program headers
    decide: statically linked means no program interpreter.
    """
    file = system.which("file")
    if file is not None:
        result = system.run([file, "-L", path])
        if result is not None:
            status, out = result
            static = status == 0 and ("statically linked" in out or "static-pie linked" in out)
            text = out.split(":", 1)[-1].strip()
            how = next((phrase for phrase in ("static-pie linked", "statically linked", "dynamically linked")
                        if phrase in text), text[:80] or f"exit status {status}")
            return static, f"file -L: {how}"
    try:
        dynamic = elf_interpreter(system.read_head(path))
    except OSError as exc:
        return False, f"unreadable ({exc.strerror})"
    if dynamic is None:
        return False, "not an ELF executable"
    return (not dynamic), "ELF headers: " + ("dynamically linked" if dynamic else "statically linked")


def _version_key(name: str) -> list[int]:
    return [int(x) for x in re.findall(r"\d+", name)]


def find_kernel(explicit: str | None = None, system: System | None = None) -> tuple[Path, str]:
    """The kernel image and its version: the newest /boot/vmlinuz-* whose /lib/modules/<version>
    tree holds vcan.ko (or the image given)."""
    system = system or this_machine()
    if explicit:
        image = os.path.abspath(explicit)
        if not system.is_file(image):
            raise VmError(f"kernel image {explicit} not found")
        candidates = [image]
    else:
        candidates = sorted(system.glob("/boot/vmlinuz-*"), key=lambda p: _version_key(Path(p).name), reverse=True)
    for image in candidates:
        version = Path(image).name.removeprefix("vmlinuz-")
        if system.glob(f"/lib/modules/{version}/{VCAN_MODULE}"):
            return Path(image), version
    if explicit:
        raise VmError(f"kernel {explicit}: no /lib/modules/{Path(explicit).name.removeprefix('vmlinuz-')}"
                      f"/{VCAN_MODULE}; install a kernel with: {apt_line(['linux-image-amd64'])}")
    looked = ", ".join(Path(c).name for c in candidates) or "none"
    raise VmError(f"no /boot/vmlinuz-* with vcan.ko in its /lib/modules/<version> tree (kernels: {looked}); "
                  f"install one with: {apt_line(['linux-image-amd64'])}")


def find_vng(system: System | None = None) -> str:
    system = system or this_machine()
    vng = system.which("vng")
    if vng is None:
        raise VmError(f"virtme-ng (vng) not found; install it with: {pip_line(system, ['virtme-ng'])}")
    return vng


# --- the one list -------------------------------------------------------------------------------------

def apt_line(packages: list[str]) -> str:
    return "apt-get update && apt-get install -y --no-install-recommends " + " ".join(packages)


def pip_line(system: System, requirements: list[str]) -> str:
    return f"{shlex.quote(system.python)} -m pip install " + " ".join(shlex.quote(r) for r in requirements)


def _all_found(names: tuple[str, ...] | list[str], find: Callable[[str], str | None], absent_text: str) -> str:
    """The paths of ``names`` by ``find``, or Missing naming those it did not find."""
    found = {name: find(name) for name in names}
    absent = [name for name, path in found.items() if path is None]
    if absent:
        raise Missing(f"{', '.join(absent)} {absent_text}")
    return ", ".join(found.values())  # type: ignore[arg-type]


def _check_can_utils(system: System, kernel: str | None) -> str:
    return _all_found(CAN_UTILS, system.which, "not on PATH")


def _check_qemu(system: System, kernel: str | None) -> str:
    return _all_found(["qemu-system-x86_64"], system.which, "not on PATH")


def _check_kernel(system: System, kernel: str | None) -> str:
    try:
        image, version = find_kernel(kernel, system)
    except VmError as exc:
        raise Missing(str(exc).split("; install", 1)[0]) from None
    module = system.glob(f"/lib/modules/{version}/{VCAN_MODULE}")[0]
    return f"{image} with {module}"


def _check_kmod(system: System, kernel: str | None) -> str:
    return _all_found(("modprobe", "depmod"), lambda name: find_binary(system, [name]), "not found")


def _check_busybox(system: System, kernel: str | None) -> str:
    busybox = find_busybox(system)
    if busybox is None:
        raise Missing("no busybox-static, busybox.static or busybox on PATH or in "
                      + ", ".join(_VIRTME_DIRS))
    static, how = busybox_linkage(system, busybox)
    if not static:
        raise Missing(f"{busybox} is not statically linked ({how}), and virtme-ng takes no other")
    return f"{busybox} ({how})"


def _check_file(system: System, kernel: str | None) -> str:
    return _all_found(["file"], system.which, "not on PATH")


def _check_ip(system: System, kernel: str | None) -> str:
    return _all_found(["ip"], lambda name: find_binary(system, [name]), "not found")


def _check_vng(system: System, kernel: str | None) -> str:
    vng = system.which("vng")
    if vng is None:
        raise Missing(f"vng not in {Path(system.python).parent} or on PATH")
    return vng


SCOPES = ("vcan", "vm")
SCOPE_TEXT = {"vcan": "the vcan suite", "vm": "hil vm"}


@dataclass(frozen=True)
class Prerequisite:
    """One thing the vcan suite or the VM path needs: what it is, how it is checked, how it is installed."""

    name: str        #: what it is, as the messages name it
    purpose: str     #: what needs it
    checked: str     #: how it is checked, in words (the check function does it)
    kind: str        #: "apt" (a Debian package) or "pip" (a requirement for this Python's pip)
    package: str     #: the Debian package or pip requirement that provides it
    scopes: tuple[str, ...]  #: "vcan": the vcan suite on any kernel; "vm": running it in hil vm
    check: Callable[[System, "str | None"], str]  #: what was found, or raises Missing

    def install_line(self, system: System) -> str:
        return apt_line([self.package]) if self.kind == "apt" else pip_line(system, [self.package])


PREREQUISITES: tuple[Prerequisite, ...] = (
    Prerequisite("can-utils", "the vcan suite's peers, natively and in the VM",
                 "candump, cansend, cangen, canplayer and canbusload on PATH",
                 "apt", "can-utils", ("vcan", "vm"), _check_can_utils),
    Prerequisite("qemu-system-x86_64", "runs the VM (vng starts it from PATH)",
                 "qemu-system-x86_64 on PATH",
                 "apt", "qemu-system-x86", ("vm",), _check_qemu),
    Prerequisite("kernel with vcan", "the guest kernel and its modules",
                 "a /boot/vmlinuz-<version> (newest first, or --kernel) whose /lib/modules/<version> "
                 "holds kernel/drivers/net/can/vcan.ko*",
                 "apt", "linux-image-amd64", ("vm",), _check_kernel),
    Prerequisite("modprobe, depmod", "virtme-ng resolves the guest's modules with them, the guest loads vcan",
                 "modprobe and depmod on PATH or in /usr/local/bin, /usr/local/sbin, /usr/bin, /usr/sbin, /bin, "
                 "/sbin (as virtme-ng looks)",
                 "apt", "kmod", ("vm",), _check_kmod),
    Prerequisite("busybox-static", "virtme-ng builds the guest's initramfs from a statically linked busybox",
                 "the first of busybox-static, busybox.static, busybox on PATH or in /usr/local/bin, "
                 "/usr/local/sbin, /usr/bin, /usr/sbin, /bin, /sbin (virtme-ng's search), and file -L on it "
                 "says statically linked or static-pie linked (virtme-ng's test)",
                 "apt", "busybox-static", ("vm",), _check_busybox),
    Prerequisite("file", "virtme-ng runs file -L on busybox (no file: it stops) and file on the kernel "
                 "for its version", "file on PATH",
                 "apt", "file", ("vm",), _check_file),
    Prerequisite("ip", "the guest creates the vcan interfaces with ip link",
                 "ip on PATH or in the folders virtme-ng searches",
                 "apt", "iproute2", ("vm",), _check_ip),
    Prerequisite("vng", "virtme-ng, the VM runner",
                 "vng next to this Python or on PATH",
                 "pip", "virtme-ng", ("vm",), _check_vng),
)


@dataclass(frozen=True)
class Status:
    prerequisite: Prerequisite
    present: bool
    detail: str  #: what was found, or what is missing


def check(scope: str = "vm", kernel: str | None = None, system: System | None = None) -> list[Status]:
    """Every prerequisite of ``scope``, checked on ``system``."""
    if scope not in SCOPES:
        raise VmError(f"unknown scope {scope!r}; choose from {list(SCOPES)}")
    system = system or this_machine()
    statuses = []
    for item in PREREQUISITES:
        if scope not in item.scopes:
            continue
        try:
            statuses.append(Status(item, True, item.check(system, kernel)))
        except Missing as exc:
            statuses.append(Status(item, False, str(exc)))
    return statuses


def missing_packages(statuses: list[Status], kind: str) -> list[str]:
    """The Debian packages (kind "apt") or pip requirements (kind "pip") of what is missing, once each."""
    names: list[str] = []
    for s in statuses:
        if not s.present and s.prerequisite.kind == kind and s.prerequisite.package not in names:
            names.append(s.prerequisite.package)
    return names


def require(scope: str = "vm", kernel: str | None = None, system: System | None = None) -> list[Status]:
    """The statuses when everything is present; otherwise :class:`PrerequisitesMissing`, whose
    message installs them all and whose ``lines`` name each missing one with its install line."""
    system = system or this_machine()
    statuses = check(scope, kernel, system)
    missing = [s for s in statuses if not s.present]
    if not missing:
        return statuses
    each = []
    for s in missing:
        item = s.prerequisite
        package = "" if item.package == item.name else f" ({item.package})"
        each.append(f"missing {item.name}{package}: {s.detail}; install with: {item.install_line(system)}")
    lines = []
    if apt := missing_packages(statuses, "apt"):
        lines.append(apt_line(apt))
    if pip := missing_packages(statuses, "pip"):
        lines.append(pip_line(system, pip))
    raise PrerequisitesMissing(
        f"{len(missing)} of {len(statuses)} prerequisites of {SCOPE_TEXT[scope]} missing "
        f"({', '.join(s.prerequisite.name for s in missing)}); install them all with: {' && '.join(lines)}", each)


def check_prerequisites(kernel: str | None = None, system: System | None = None) -> tuple[str, Path]:
    """vng and the kernel image when everything the VM needs is present (else see require)."""
    system = system or this_machine()
    require("vm", kernel, system)
    image, _ = find_kernel(kernel, system)
    return find_vng(system), image


def prerequisites_help() -> str:
    lines = ["Prerequisites (scope, what it is, how it is checked, package):"]
    for item in PREREQUISITES:
        scope = "vcan+vm" if "vcan" in item.scopes else "vm"
        lines.append(textwrap.fill(f"[{scope}] {item.name}: {item.checked}; {item.kind} {item.package}",
                                   width=100, initial_indent="  ", subsequent_indent="      ",
                                   break_on_hyphens=False))
    return "\n".join(lines)


# --- running ------------------------------------------------------------------------------------------

def guest_script(command: list[str], interfaces: list[str], cwd: Path) -> str:
    lines = ["#!/bin/sh", "set -e", "modprobe vcan"]
    for name in interfaces:
        lines += [f"ip link add dev {shlex.quote(name)} type vcan", f"ip link set {shlex.quote(name)} mtu {CANFD_MTU}",
                  f"ip link set up {shlex.quote(name)}"]
    lines += [f"cd {shlex.quote(str(cwd))}", "set +e", shlex.join(command), "exit $?"]
    return "\n".join(lines) + "\n"


def run_in_vm(command: list[str], interfaces: list[str], cpus: int = 2, memory: str = "2G",
              kvm: bool = False, kernel: str | None = None, workdir: Path | None = None) -> int:
    """``command`` in a VM with ``interfaces`` up; its exit status. Checks the VM's size first,
    then the prerequisites (:func:`check_prerequisites`), before anything starts."""
    check_vm_size(cpus, memory)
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


_MEMORY = re.compile(r"[1-9][0-9]*[KMGT]?")


def check_vm_size(cpus: Any, memory: Any) -> None:
    """A VM qemu can start: ``cpus`` a whole number >= 1, ``memory`` as qemu's -m takes it
    (``2G``, ``512M``, a number of MiB); else one :class:`VmError` naming the flag."""
    if isinstance(cpus, bool) or not isinstance(cpus, int) or cpus < 1:
        raise VmError(f"--cpus must be a whole number >= 1, got {cpus!r}")
    if not isinstance(memory, str) or not _MEMORY.fullmatch(memory):
        raise VmError(f"--memory must be a size such as 2G or 512M (K, M, G, T; a plain number is MiB), got {memory!r}")


def hil_executable() -> Path:
    """This environment's ``hil`` script (next to the running Python)."""
    return Path(sys.executable).with_name("hil")


def run_hil_in_vm(hil_argv: list[str], out_dir: str | Path, channels: Sequence[str] = ("vcan0",), *,
                  cpus: int = 2, memory: str = "2G", kvm: bool = False, kernel: str | None = None) -> int:
    """``hil vm -- <this venv>/bin/hil HIL_ARGV``; the exit status of that command in the VM.

    The guest starts in the current folder and may write only below ``out_dir`` (created): the
    command's output paths belong there. The scratch folders :func:`run_in_vm` leaves there for
    its guest script (``out_dir/out/vm``, ``out_dir/out``) are removed when empty.
    """
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    try:
        return run_in_vm([str(hil_executable()), *hil_argv], list(channels), cpus=cpus, memory=memory, kvm=kvm,
                         kernel=kernel, workdir=out)
    finally:
        for empty in (out / "out" / "vm", out / "out"):
            if empty.is_dir() and not any(empty.iterdir()):
                empty.rmdir()


def run_hil_in_vm_json(hil_argv: list[str], report: str | Path, out_dir: str | Path | None = None,
                       channels: Sequence[str] = ("vcan0",), **vm_options: Any) -> tuple[int, dict[str, Any] | None]:
    """:func:`run_hil_in_vm` for a command that writes a JSON report to ``report``: the exit status
    and that report, or None when the command failed or wrote none (a report left from before is
    removed first). ``out_dir`` defaults to the report's folder."""
    report = Path(report)
    report.unlink(missing_ok=True)
    status = run_hil_in_vm(hil_argv, report.parent if out_dir is None else out_dir, channels, **vm_options)
    if status != 0 or not report.is_file():
        return status, None
    return status, json.loads(report.read_text())
