"""The wheel carries the packages and the DBC, and no tests; the layering holds."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_contains_dbc_and_not_tests(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(ROOT)],
        check=True, capture_output=True,
    )
    (wheel,) = tmp_path.glob("hil_suspension-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "dbc/suspension.dbc" in names
    for pkg in ("plant", "ecu", "dbc", "runtime", "tools"):
        assert f"{pkg}/__init__.py" in names
    assert not any(n.startswith("tests/") for n in names)
    assert "tools/scenarios/paper-iwm-groundhook.toml" in names  # hil run paper-iwm-groundhook when installed
    assert "tools/pytest_plugin.py" in names
    (entry_points,) = [n for n in names if n.endswith("entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "[pytest11]" in text and "tools.pytest_plugin" in text and "hil = tools.cli:main" in text


def test_plant_and_ecu_never_import_each_other_nor_tools():
    code = (
        "import sys, importlib\n"
        "for side, other in (('ecu', 'plant'), ('plant', 'ecu')):\n"
        "    for m in [k for k in sys.modules if k.split('.')[0] in ('ecu','plant','tools')]: del sys.modules[m]\n"
        "    for mod in ('node', 'core', '__main__'):\n"
        "        importlib.import_module(f'{side}.{mod}')\n"
        "    bad = [k for k in sys.modules if k.split('.')[0] in (other, 'tools')]\n"
        "    assert not bad, (side, bad)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_hil_imports_only_the_chosen_subcommand():
    # start-up time matters in the VM (Python there is ~10x slower): `hil log` must not pull in
    # the estimator (filterpy -> scipy.stats) or matplotlib
    import subprocess
    import sys

    code = ("import sys; from tools import cli; p = cli.build_parser(cli._chosen(['--debug', 'vcan', 'up'])); "
            "print(sorted(m for m in ('filterpy', 'matplotlib', 'tools.run', 'tools.paper') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    from tools import cli

    assert cli._chosen(["-v", "log", "x.log"]) == "log"
    assert cli._chosen(["--help"]) is None and cli._chosen(["nonsense"]) is None
