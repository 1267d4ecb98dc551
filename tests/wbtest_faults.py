"""Controllers for the fault suite (tests/test_faults_suite.py): each does one thing a
controller should not, so the run's message, exit code and file status can be checked."""
from __future__ import annotations

from wbtest_controllers import Hold


class Interrupting(Hold):
    """Raises KeyboardInterrupt from its tick: a controller error, not a Ctrl-C."""

    def step(self, t, y, u, log) -> None:
        super().step(t, y, u, log)
        if self.ticks > 20:
            raise KeyboardInterrupt


class Opaque:
    """Not JSON: no dict, no number, no string."""

    def __repr__(self) -> str:
        return "<Opaque>"


class PlainSummary(Hold):
    """summary() returns a plain object instead of a dict."""

    def summary(self):
        return Opaque()


class PlainBlocks(Hold):
    """summary() holds a value JSON cannot carry."""

    def summary(self) -> dict:
        return {"gain": 2.0, "state": Opaque()}
