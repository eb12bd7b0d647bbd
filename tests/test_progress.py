"""The commands' progress bars (hil_suspension.cli.progress): on stderr, only when it is a terminal."""

from __future__ import annotations

import io
import sys

from hil_suspension.cli.progress import progress_bar, progress_wrapper


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_there_is_no_bar_at_all(monkeypatch):
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert progress_bar(total=3) is None and progress_wrapper(unit="frame") is None


def test_on_a_terminal_the_bar_draws_on_stderr_and_leaves_nothing_unless_asked(monkeypatch):
    monkeypatch.setattr(sys, "stderr", _Terminal())
    bar = progress_bar(total=3, unit="case")
    assert bar.fp is not None and not bar.leave and bar.total == 3 and bar.unit == "case"
    bar.update(3)
    bar.close()
    assert bar.n == 3 and "0/3 " in sys.stderr.getvalue()  # drawn on stderr (tqdm redraws at most every 0.1 s)
    kept = progress_bar(total=1, leave=True)
    assert kept.leave
    kept.close()
    wrapped = progress_wrapper(unit="frame", desc="reading")
    assert list(wrapped(iter(range(4)))) == [0, 1, 2, 3] and "reading" in sys.stderr.getvalue()
