"""Real-time pacing: the master's controller ticks held to the wall clock.

With `plant.pacing: realtime` (or `icpwb run --realtime`) tick i of a run may start no
earlier than its deadline `start + i * period` on the monotonic clock, `start` being the
wall time of the first tick. Deadlines are counted from the start, never from the
previous tick, so a late tick does not push the later ones back: the run catches up and
its paced span stays the simulated duration. The driver waits before each tick; the
steps in between run at full speed (the compiled or the Python stepper alike), and the
run's end waits for the deadline of its last simulated instant.

Measured per tick (the run file's /pacing stream and the summary's
`controller.lateness_us`): lateness = tick start minus its deadline (>= 0: the sleep's
wake-up delay when the tick was early, the overrun when it was not), and an overrun
count: the ticks whose deadline had already passed when the previous period's work
(the plant's steps, the previous tick, writing the run file) was done. A scenario's
`plant.max_lateness_ms` ends the run, failed, at the first tick later than that.
"""
from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from icpwb.cosim.results.metrics import percentiles_us
from icpwb.errors import ControllerError

__all__ = ["LateTick", "Pacer", "lateness_block"]


class LateTick(ControllerError):
    """A real-time tick started later than the scenario's plant.max_lateness_ms."""


class Pacer:
    """Waits for the deadline of each controller tick and records how late it started.

    `ticks`: communication steps per tick; `period_s`: the tick's wall-clock period;
    `max_lateness_ms`: None, or the lateness that fails the run; `record(t, late_us,
    overrun)`: called once per tick (the run file's /pacing stream)."""

    def __init__(self, period_s: float, ticks: int, max_lateness_ms: float | None = None,
                 record: Callable[[float, float, bool], None] | None = None,
                 clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep):
        if not period_s > 0 or ticks < 1:
            raise ValueError(f"pacing needs a positive period and ticks >= 1, got {period_s} s, {ticks}")
        self.period_ns = int(round(period_s * 1e9))
        self.ticks = ticks
        self.limit_us = None if max_lateness_ms is None else float(max_lateness_ms) * 1e3
        self.record = record
        self.clock, self.sleep = clock, sleep
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.late_us: list[float] = []
        self.overruns = 0

    def _until(self, deadline: int) -> tuple[int, bool]:
        """Sleep until `deadline` (ns, monotonic): (the time woken, it was already past)."""
        now = self.clock()
        if now >= deadline:
            return now, True
        while now < deadline:  # time.sleep may wake a little early on some systems
            self.sleep((deadline - now) / 1e9)
            now = self.clock()
        return now, False

    def wait(self, k: int, h: float) -> None:
        """Before step k (time k h): if a tick is due, wait for its deadline."""
        if k % self.ticks:
            return
        i = k // self.ticks
        if self.start_ns is None:  # the first tick sets the clock: on time by definition
            now, overrun = self.clock(), False
            self.start_ns = deadline = now - i * self.period_ns
        else:
            deadline = self.start_ns + i * self.period_ns
            now, overrun = self._until(deadline)
        late = (now - deadline) / 1e3
        self.late_us.append(late)
        self.overruns += overrun
        if self.record is not None:
            self.record(k * h, late, overrun)
        if self.limit_us is not None and late > self.limit_us:
            raise LateTick(f"real-time pacing: the tick at t={k * h:.6g} s started "
                           f"{late / 1e3:.3f} ms after its deadline, over plant.max_lateness_ms "
                           f"{self.limit_us / 1e3:g} ms")

    def next_tick(self, k: int) -> int:
        """The first step after k that starts a tick (the stepper must stop there)."""
        return (k // self.ticks + 1) * self.ticks

    def finish(self, k: int) -> None:
        """The run ends after step k - 1: wait until the wall clock reaches time k h."""
        if self.start_ns is not None:
            self._until(self.start_ns + k * self.period_ns // self.ticks)
            self.end_ns = self.clock()

    def summary(self) -> dict:
        """The ticks' lateness (lateness_block) and the wall time the paced run took."""
        out = lateness_block(np.asarray(self.late_us), self.overruns)
        if self.start_ns is not None:
            end = self.end_ns if self.end_ns is not None else self.clock()
            out["paced_wall_s"] = (end - self.start_ns) / 1e9
        return out


def lateness_block(late_us: np.ndarray, overruns: int) -> dict:
    """p50, p99 and max of the ticks' lateness [us], their number n and the overruns."""
    return percentiles_us(late_us) | {"overruns": int(overruns)}
