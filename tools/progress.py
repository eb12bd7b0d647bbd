"""Progress bars of the commands: tqdm on stderr, and only when stderr is a terminal (piped, a
test, CI: nothing at all, not even tqdm's monitor thread, which a disabled bar still starts)."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterable
from typing import Any


def progress_bar(**kwargs: Any) -> Any:
    """A tqdm bar on stderr (``leave=False`` unless given) when stderr is a terminal, else ``None``."""
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(**{"file": sys.stderr, "disable": None, "leave": False, **kwargs})


def progress_wrapper(**kwargs: Any) -> Callable[[Iterable[Any]], Iterable[Any]] | None:
    """What wraps an iterable in a bar (:func:`progress_bar`'s settings), or ``None`` off a terminal:
    for the library's ``progress=`` parameters that take the frames as they are read."""
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return functools.partial(tqdm, **{"file": sys.stderr, "disable": None, "leave": False, **kwargs})
