"""The bench: the ``hil`` command, and :class:`Bench` for Python and pytest."""

from .api import Bench, RunReport
from .scenario import Scenario

__all__ = ["Bench", "RunReport", "Scenario"]
