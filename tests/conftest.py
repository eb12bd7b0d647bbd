"""Fixtures shared by the test files."""

from __future__ import annotations

import threading

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    """``--fuzz-frames N``: the size of tests/test_fuzz.py's random-frame streams. The unit suite runs a
    fifth of a million per contract, within its CI budget; ``pytest tests/test_fuzz.py --fuzz-frames
    1000000 -s`` is the million-frame run (it prints the count and the rate)."""
    parser.addoption("--fuzz-frames", type=int, default=200_000, metavar="N",
                     help="frames per contract in tests/test_fuzz.py's random stream (default 200000)")


@pytest.fixture
def no_leaked_threads():
    """Fail a test that leaves a thread (a node, notifier or bus thread) running behind it.

    Test files that start threads use it for every test: ``pytestmark = [pytest.mark.usefixtures(
    "no_leaked_threads"), ...]``.
    """
    before = set(threading.enumerate())
    yield
    leaked = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    assert not leaked, f"test leaked threads: {leaked}"


@pytest.fixture
def secoc_key(tmp_path):
    """A fresh SecOC key file (mode 0600) in the test's tmp_path, for both nodes of a pair on the
    secured contract; each node keeps its freshness values beside it (``<key>.<node>.fv``)."""
    from hil_suspension.dbc.secoc import generate_key_file

    return str(generate_key_file(tmp_path / "secoc.key"))
