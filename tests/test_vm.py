"""hil vm's prerequisites (tools/vm.py PREREQUISITES), checked on a fake machine.

The machine is a root directory under tmp_path (executables, /boot, /lib/modules, a venv) with a
fake file(1) runner: no real apt, pip or VM.  Each prerequisite is taken away in turn.
"""

from __future__ import annotations

import struct
import sys
import tomllib
from pathlib import Path

import pytest

from hil_suspension.bench import vm
from hil_suspension.cli import main

ROOT_OF_PROJECT = Path(__file__).resolve().parents[1]
VERSION = "6.1.0-58-amd64"
PATH = "/venv/bin:/usr/local/bin:/usr/bin:/usr/sbin:/bin:/sbin"
APT = "apt-get update && apt-get install -y --no-install-recommends"

# what Debian 12's file 5.44 prints for busybox-static's /bin/busybox and for a dynamic binary (/bin/ls)
FILE_STATIC = ("ELF 64-bit LSB executable, x86-64, version 1 (GNU/Linux), statically linked, "
               "BuildID[sha1]=0daa1a3855d8d19053684e2a8bd73d647939376e, for GNU/Linux 3.2.0, stripped")
FILE_DYNAMIC = ("ELF 64-bit LSB pie executable, x86-64, version 1 (SYSV), dynamically linked, "
                "interpreter /lib64/ld-linux-x86-64.so.2, for GNU/Linux 3.2.0, stripped")
FILE_STATIC_PIE = "ELF 64-bit LSB pie executable, x86-64, version 1 (SYSV), static-pie linked, stripped"

PT_LOAD, PT_DYNAMIC, PT_INTERP, PT_NOTE, PT_PHDR, PT_GNU_STACK = 1, 2, 3, 4, 6, 0x6474E551


def elf(*segment_types: int) -> bytes:
    """A 64-bit little-endian ELF header with these program header types (the rest zero)."""
    ident = b"\x7fELF" + bytes([2, 1, 1]) + bytes(9)
    header = ident + struct.pack("<HHIQQQIHHHHHH", 2, 62, 1, 0x401000, 64, 0, 0, 64, 56, len(segment_types), 64, 0, 0)
    assert len(header) == 64
    return header + b"".join(struct.pack("<II", t, 5) + bytes(48) for t in segment_types)


STATIC_ELF = elf(PT_LOAD, PT_LOAD, PT_NOTE, PT_GNU_STACK)
DYNAMIC_ELF = elf(PT_PHDR, PT_INTERP, PT_LOAD, PT_DYNAMIC, PT_GNU_STACK)


class FakeFile:
    """file(1) on the fake machine: a fixed answer per path, and a record of how it was run."""

    def __init__(self) -> None:
        self.answers: dict[str, tuple[int, str]] = {"/usr/bin/busybox": (0, FILE_STATIC)}
        self.calls: list[list[str]] = []

    def __call__(self, argv: list[str]) -> tuple[int, str] | None:
        self.calls.append(argv)
        assert argv[0].endswith("/file") and argv[1] == "-L", argv
        status, text = self.answers.get(argv[2], (0, "data"))
        return status, f"{argv[2]}: {text}\n"


class Machine:
    """A Debian 12 machine with everything the VM path needs, as a fake root directory."""

    EXECUTABLES = ["/usr/bin/candump", "/usr/bin/cansend", "/usr/bin/cangen", "/usr/bin/canplayer",
                   "/usr/bin/canbusload", "/usr/bin/qemu-system-x86_64", "/usr/bin/file", "/usr/sbin/modprobe",
                   "/usr/sbin/depmod", "/usr/sbin/ip", "/venv/bin/python", "/venv/bin/vng"]

    def __init__(self, root: Path) -> None:
        self.root = root
        self.file = FakeFile()
        for name in self.EXECUTABLES:
            self.put(name, b"#!/bin/sh\n")
        self.put("/usr/bin/busybox", STATIC_ELF)
        self.put(f"/boot/vmlinuz-{VERSION}", b"bzImage", mode=0o644)
        self.put(f"/lib/modules/{VERSION}/kernel/drivers/net/can/vcan.ko.xz", b"module", mode=0o644)
        self.system = vm.System(root=root, path=PATH, python="/venv/bin/python", run=self.file)

    def put(self, path: str, body: bytes, mode: int = 0o755) -> None:
        real = self.root / path.lstrip("/")
        real.parent.mkdir(parents=True, exist_ok=True)
        real.write_bytes(body)
        real.chmod(mode)

    def remove(self, path: str) -> None:
        (self.root / path.lstrip("/")).unlink()


@pytest.fixture
def machine(tmp_path, monkeypatch):
    m = Machine(tmp_path / "root")
    monkeypatch.setattr(vm, "this_machine", lambda: m.system)
    return m


def hil(capsys, *argv):
    try:
        status = main(["vm", *argv])
    except SystemExit as exc:
        status = exc.code
    out, err = capsys.readouterr()
    return status, out.splitlines(), err.splitlines()


def assert_only_missing(capsys, name: str, install: str, detail: str) -> None:
    """hil vm --check fails naming exactly this one prerequisite, with its install line."""
    status, out, err = hil(capsys, "--check")
    assert status == 2 and out == [], (out, err)
    assert len(err) == 2, err
    assert err[0].startswith(f"missing {name}") and detail in err[0], err
    assert err[0].endswith(f"; install with: {install}"), err
    assert err[1].startswith(f"error: 1 of 8 prerequisites of hil vm missing ({name}); install them all with: "), err
    assert err[1].endswith(install.removeprefix("apt-get update && ")), err


def test_all_present_is_ok_with_what_was_found(machine, capsys):
    status, out, err = hil(capsys, "--check")
    assert status == 0 and err == []
    assert out[0] == "ok: 8 of 8 prerequisites of hil vm present"
    found = dict(line.strip().split(": ", 1) for line in out[1:])
    assert found == {
        "can-utils": "/usr/bin/candump, /usr/bin/cansend, /usr/bin/cangen, /usr/bin/canplayer, /usr/bin/canbusload",
        "qemu-system-x86_64": "/usr/bin/qemu-system-x86_64",
        "kernel with vcan": f"/boot/vmlinuz-{VERSION} with /lib/modules/{VERSION}/kernel/drivers/net/can/vcan.ko.xz",
        "modprobe, depmod": "/usr/sbin/modprobe, /usr/sbin/depmod",
        "busybox-static": "/usr/bin/busybox (file -L: statically linked)",
        "file": "/usr/bin/file",
        "ip": "/usr/sbin/ip",
        "vng": "/venv/bin/vng",
    }
    assert machine.file.calls == [["/usr/bin/file", "-L", "/usr/bin/busybox"]]  # virtme-ng's own test
    for kind in ("apt", "pip"):
        assert hil(capsys, "--missing", kind) == (0, [], [])


@pytest.mark.parametrize("gone, name, package, detail", [
    ("/usr/bin/candump", "can-utils", "can-utils", "candump not on PATH"),
    ("/usr/bin/cansend", "can-utils", "can-utils", "cansend not on PATH"),
    ("/usr/bin/cangen", "can-utils", "can-utils", "cangen not on PATH"),
    ("/usr/bin/canplayer", "can-utils", "can-utils", "canplayer not on PATH"),
    ("/usr/bin/canbusload", "can-utils", "can-utils", "canbusload not on PATH"),
    ("/usr/bin/qemu-system-x86_64", "qemu-system-x86_64", "qemu-system-x86", "qemu-system-x86_64 not on PATH"),
    (f"/boot/vmlinuz-{VERSION}", "kernel with vcan", "linux-image-amd64", "(kernels: none)"),
    ("/usr/sbin/modprobe", "modprobe, depmod", "kmod", "modprobe not found"),
    ("/usr/sbin/depmod", "modprobe, depmod", "kmod", "depmod not found"),
    ("/usr/bin/busybox", "busybox-static", "busybox-static", "no busybox-static, busybox.static or busybox"),
    ("/usr/bin/file", "file", "file", "file not on PATH"),
    ("/usr/sbin/ip", "ip", "iproute2", "ip not found"),
])
def test_each_missing_apt_prerequisite_fails_the_check_with_its_install_line(machine, capsys, gone, name, package,
                                                                              detail):
    machine.remove(gone)
    assert_only_missing(capsys, name, f"{APT} {package}", detail)
    assert hil(capsys, "--missing", "apt") == (0, [package], [])
    assert hil(capsys, "--missing", "pip") == (0, [], [])


def test_missing_vng_is_the_pip_requirement_for_this_python(machine, capsys):
    machine.remove("/venv/bin/vng")
    assert_only_missing(capsys, "vng", "/venv/bin/python -m pip install virtme-ng", "vng not in /venv/bin or on PATH")
    assert hil(capsys, "--missing", "pip") == (0, ["virtme-ng"], [])
    assert hil(capsys, "--missing", "apt") == (0, [], [])


def test_a_dynamically_linked_busybox_is_missing_busybox_static(machine, capsys):
    machine.file.answers["/usr/bin/busybox"] = (0, FILE_DYNAMIC)
    assert_only_missing(capsys, "busybox-static", f"{APT} busybox-static",
                        "/usr/bin/busybox is not statically linked (file -L: dynamically linked)")
    assert hil(capsys, "--missing", "apt") == (0, ["busybox-static"], [])


def test_busybox_as_virtme_ng_judges_it(machine, capsys):
    machine.file.answers["/usr/bin/busybox"] = (0, FILE_STATIC_PIE)  # accepted too
    assert hil(capsys, "--missing", "apt") == (0, [], [])
    machine.file.answers["/usr/bin/busybox"] = (1, FILE_STATIC)  # file failing: not static (CalledProcessError)
    assert hil(capsys, "--missing", "apt") == (0, ["busybox-static"], [])


def test_busybox_is_searched_in_virtme_ngs_order(machine, capsys):
    # a dynamic busybox first on PATH shadows the static /usr/bin/busybox: virtme-ng takes the first it finds
    machine.put("/venv/bin/busybox", DYNAMIC_ELF)
    machine.file.answers["/venv/bin/busybox"] = (0, FILE_DYNAMIC)
    status, out, err = hil(capsys, "--check")
    assert status == 2 and "missing busybox-static: /venv/bin/busybox is not statically linked" in err[0], err
    # but the name busybox-static comes before busybox, even off PATH in /usr/local/sbin
    machine.put("/usr/local/sbin/busybox-static", STATIC_ELF)
    machine.file.answers["/usr/local/sbin/busybox-static"] = (0, FILE_STATIC)
    status, out, err = hil(capsys, "--check")
    assert status == 0 and "  busybox-static: /usr/local/sbin/busybox-static (file -L: statically linked)" in out


def test_without_file_busyboxs_elf_headers_decide(machine, capsys):
    machine.remove("/usr/bin/file")
    assert hil(capsys, "--missing", "apt") == (0, ["file"], [])  # the static busybox still counts
    machine.put("/usr/bin/busybox", DYNAMIC_ELF)
    assert hil(capsys, "--missing", "apt") == (0, ["busybox-static", "file"], [])
    status, out, err = hil(capsys, "--check")
    assert status == 2 and len(err) == 3
    assert err[0].startswith("missing busybox-static: /usr/bin/busybox is not statically linked "
                             "(ELF headers: dynamically linked)")
    assert err[1].startswith("missing file: file not on PATH")
    assert err[2].endswith(f"install them all with: {APT} busybox-static file")
    assert machine.file.calls == []


def test_elf_interpreter():
    assert vm.elf_interpreter(STATIC_ELF) is False
    assert vm.elf_interpreter(DYNAMIC_ELF) is True
    assert vm.elf_interpreter(b"#!/bin/sh\n" + bytes(100)) is None
    assert vm.elf_interpreter(DYNAMIC_ELF[:100]) is None  # program headers cut off: cannot tell


def test_a_kernel_without_vcan_is_missing(machine, capsys):
    machine.remove(f"/lib/modules/{VERSION}/kernel/drivers/net/can/vcan.ko.xz")
    (machine.root / f"lib/modules/{VERSION}/kernel/drivers/net/can").mkdir(parents=True, exist_ok=True)
    assert_only_missing(capsys, "kernel with vcan", f"{APT} linux-image-amd64",
                        f"no /boot/vmlinuz-* with vcan.ko in its /lib/modules/<version> tree (kernels: vmlinuz-{VERSION})")
    assert hil(capsys, "--missing", "apt") == (0, ["linux-image-amd64"], [])


def test_the_newest_kernel_with_vcan_is_taken(machine, capsys):
    machine.put("/boot/vmlinuz-6.12.0-1-amd64", b"bzImage")  # newer, but no modules tree
    machine.put("/boot/vmlinuz-5.10.0-9-amd64", b"bzImage")
    machine.put("/lib/modules/5.10.0-9-amd64/kernel/drivers/net/can/vcan.ko", b"module")
    image, version = vm.find_kernel(system=machine.system)
    assert (str(image), version) == (f"/boot/vmlinuz-{VERSION}", VERSION)
    status, out, err = hil(capsys, "--check", "--kernel", str(machine.root / "nowhere"))
    assert status == 2 and "kernel " in err[0] and "not found" in err[0], err


def test_several_missing_list_exactly_those_packages(machine, capsys):
    for gone in ("/usr/bin/canplayer", f"/boot/vmlinuz-{VERSION}", "/usr/bin/busybox", "/venv/bin/vng"):
        machine.remove(gone)
    assert hil(capsys, "--missing", "apt") == (0, ["can-utils", "linux-image-amd64", "busybox-static"], [])
    assert hil(capsys, "--missing", "pip") == (0, ["virtme-ng"], [])
    status, out, err = hil(capsys, "--check")
    assert status == 2 and out == []
    assert [line.split(":")[0] for line in err[:-1]] == [
        "missing can-utils", "missing kernel with vcan (linux-image-amd64)", "missing busybox-static",
        "missing vng (virtme-ng)"]
    assert err[-1] == ("error: 4 of 8 prerequisites of hil vm missing (can-utils, kernel with vcan, busybox-static, "
                       f"vng); install them all with: {APT} can-utils linux-image-amd64 busybox-static && "
                       "/venv/bin/python -m pip install virtme-ng")


def test_scope_vcan_asks_only_for_can_utils(machine, capsys):
    for gone in ("/usr/bin/qemu-system-x86_64", f"/boot/vmlinuz-{VERSION}", "/usr/bin/busybox", "/venv/bin/vng"):
        machine.remove(gone)
    status, out, err = hil(capsys, "--check", "--scope", "vcan")
    assert status == 0 and err == [] and out[0] == "ok: 1 of 1 prerequisites of the vcan suite present"
    assert hil(capsys, "--missing", "apt", "--scope", "vcan") == (0, [], [])
    assert hil(capsys, "--missing", "pip", "--scope", "vcan") == (0, [], [])
    machine.remove("/usr/bin/cangen")
    assert hil(capsys, "--missing", "apt", "--scope", "vcan") == (0, ["can-utils"], [])
    status, out, err = hil(capsys, "--check", "--scope", "vcan")
    assert status == 2 and err[0] == f"missing can-utils: cangen not on PATH; install with: {APT} can-utils"
    assert err[1].startswith("error: 1 of 1 prerequisites of the vcan suite missing (can-utils)")


def test_running_a_vm_checks_the_same_list_first(machine, capsys, monkeypatch):
    def no_vm(*args, **kwargs):
        raise AssertionError("the VM must not start")

    monkeypatch.setattr(vm.subprocess, "run", no_vm)
    assert vm.check_prerequisites(system=machine.system) == ("/venv/bin/vng", Path(f"/boot/vmlinuz-{VERSION}"))
    machine.file.answers["/usr/bin/busybox"] = (0, FILE_DYNAMIC)
    status, out, err = hil(capsys, "--", "true")
    assert status == 2 and err[0].startswith("missing busybox-static: ") and err[1].startswith("error: 1 of 8"), err


def test_the_vm_extra_is_the_lists_pip_requirement():
    extras = tomllib.loads((ROOT_OF_PROJECT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert extras["vm"] == [p.package for p in vm.PREREQUISITES if p.kind == "pip"] == ["virtme-ng"]


def test_every_prerequisite_says_what_it_is_how_it_is_checked_and_installed():
    system = vm.System(root="/nonexistent", path="", python="/py")
    assert len({p.name for p in vm.PREREQUISITES}) == len(vm.PREREQUISITES)
    for p in vm.PREREQUISITES:
        assert p.name and p.purpose and p.checked and p.package and set(p.scopes) <= set(vm.SCOPES)
        assert p.install_line(system) == (f"{APT} {p.package}" if p.kind == "apt" else f"/py -m pip install {p.package}")


def test_help_is_plain_text_with_the_list(capsys):
    status, out, err = hil(capsys, "--help")
    text = " ".join(" ".join(out).split())  # wrapped lines joined
    assert status == 0 and "``" not in text and ":func:" not in text and ":class:" not in text
    for p in vm.PREREQUISITES:
        assert f"{p.name}: " in text and f"{p.kind} {p.package}" in text


def test_check_takes_no_command_and_scope_needs_check(machine, capsys):
    status, out, err = hil(capsys, "--check", "--", "true")
    assert status == 2 and err == ["error: --check and --missing take no command"]
    status, out, err = hil(capsys, "--scope", "vm", "--", "true")
    assert status == 2 and err == ["error: --scope goes with --check or --missing"]


def test_every_vcan_test_is_in_a_file_the_vcan_suite_runs():
    # tests/run.sh runs `pytest -m vcan tests/test_vcan*.py` (collecting only those files keeps the slow
    # guest from importing the whole unit suite): a vcan-marked test elsewhere would never run
    tests = Path(__file__).resolve().parent
    run_sh = (tests / "run.sh").read_text()
    assert run_sh.count("-m vcan -p no:cacheprovider -p no:hypothesispytest tests/test_vcan*.py") == 2  # native and in the VM
    marked = {p.name for p in tests.glob("*.py") if "pytest.mark.vcan" in p.read_text()}
    assert marked and all(name.startswith("test_vcan") for name in marked - {Path(__file__).name}), marked


def test_bound_raw_sockets_are_counted_from_the_kernels_receive_lists(tmp_path):
    # as /proc/net/can/rcvlist_all shows candump bound to vcan0 (read off the emulated guest)
    from hil_suspension.benchmarks.busload import raw_receivers

    (tmp_path / "rcvlist_all").write_text(
        "\nreceive list 'rx_all':\n  (any: no entry)\n"
        "  device   can_id   can_mask      function          userdata       matches  ident\n"
        "   vcan0     000    00000000  00000000b3015f46  00000000d67e831a         0  raw\n"
        "   vcan1     000    00000000  00000000b3015f46  00000000d67e831a         0  raw\n")
    (tmp_path / "rcvlist_fil").write_text(
        "\nreceive list 'rx_fil':\n  device   can_id   can_mask      function          userdata       matches  ident\n"
        "   vcan0     200    000007ff  00000000b3015f46  00000000d67e831a        12  raw\n"
        "   vcan0     300    000007ff  00000000b3015f46  00000000d67e831a         0  bcm\n")
    assert raw_receivers("vcan0", tmp_path) == 2
    assert raw_receivers("vcan1", tmp_path) == 1
    assert raw_receivers("vcan2", tmp_path) == 0
    assert raw_receivers("vcan0", tmp_path / "absent") == 0  # can-raw not loaded yet


class FakeVm:
    """vm.run_in_vm replaced: records the call, runs ``guest(command)`` as if inside, leaves the
    guest script's scratch folder behind as run_in_vm does."""

    def __init__(self, guest=None, status: int = 0) -> None:
        self.calls: list[tuple[list[str], list[str], Path]] = []
        self.guest = guest or (lambda command: None)
        self.status = status

    def __call__(self, command, interfaces, workdir=None, **kwargs):
        self.calls.append((command, interfaces, workdir))
        (workdir / "out" / "vm").mkdir(parents=True, exist_ok=True)
        self.guest(command)
        return self.status


def test_run_hil_in_vm_runs_this_venvs_hil_with_out_dir_writable_and_cleans_up(tmp_path, monkeypatch):
    fake = FakeVm(status=5)
    monkeypatch.setattr(vm, "run_in_vm", fake)
    out = tmp_path / "run"
    assert vm.run_hil_in_vm(["run", "--json"], out, channels=("vcan1",)) == 5
    ((command, interfaces, workdir),) = fake.calls
    assert command == [str(Path(sys.executable).with_name("hil")), "run", "--json"]
    assert interfaces == ["vcan1"] and workdir == out.resolve()
    assert out.is_dir() and not (out / "out").exists()
    (out / "out" / "keep").mkdir(parents=True)  # a folder of the user's is left alone
    vm.run_hil_in_vm(["run"], out)
    assert (out / "out" / "keep").is_dir() and not (out / "out" / "vm").exists()


def test_run_hil_in_vm_json_reads_the_report_back_and_never_a_stale_one(tmp_path, monkeypatch):
    report = tmp_path / "bench" / "r.json"
    monkeypatch.setattr(vm, "run_in_vm", FakeVm(lambda command: report.write_text('{"a": 1}')))
    assert vm.run_hil_in_vm_json(["bench"], report) == (0, {"a": 1})
    monkeypatch.setattr(vm, "run_in_vm", FakeVm())  # writes nothing: the old report does not count
    assert vm.run_hil_in_vm_json(["bench"], report) == (0, None)
    monkeypatch.setattr(vm, "run_in_vm", FakeVm(lambda command: report.write_text("{}"), status=1))
    assert vm.run_hil_in_vm_json(["bench"], report) == (1, None)


def test_bench_busload_in_the_vm_reads_its_report_or_its_error_back(tmp_path, monkeypatch, capsys):
    out = tmp_path / "busload"

    def guest(command):
        assert command[1:3] == ["bench", "busload"] and command[command.index("--out") + 1] == str(out)
        (out / "error.txt").write_text("this benchmark needs vcan: none here\n")
        return 2

    monkeypatch.setattr(vm, "run_in_vm", FakeVm(guest, status=2))
    status = main(["bench", "busload", "--vm", "--out", str(out)])
    err = capsys.readouterr().err.splitlines()
    assert status == 2 and err == ["error: the benchmark inside 'hil vm' failed (exit status 2): "
                                   "this benchmark needs vcan: none here"]
    assert not (out / "out").exists()


def test_a_bench_in_the_vm_names_each_missing_prerequisite_first(machine, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    machine.remove("/usr/bin/qemu-system-x86_64")
    status = main(["bench", "latency", "--vm"])
    err = capsys.readouterr().err.splitlines()
    assert status == 2 and len(err) == 2
    assert err[0].startswith("missing qemu-system-x86_64 (qemu-system-x86): ")
    assert err[1].startswith("error: 1 of 8 prerequisites of hil vm missing (qemu-system-x86_64)")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
