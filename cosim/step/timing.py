"""A real-time target's timing in the controller call path: computation delay and jitter.

Off by default (scenario `controller.timing`); the master then ticks on the exact grid and
applies each command at its own tick, and never creates a TickTiming. When on:

- `delay_ticks: 1`: the command computed from the measurement y_k is applied at tick k+1,
  as on a target that reads at the start of a tick and writes at the start of the next;
  the first tick applies the actuators' start values.
- `jitter_s`: tick k samples the measurements (and applies its command) at the nominal
  time k*T plus a lateness drawn uniformly from {0, h, ..., jitter_s} (h the
  communication step), from a generator of its own seeded by the scenario's seed, so the
  measurement noise draws are those of the ideal run. The controller is told the nominal
  time k*T, as a target's controller counts its ticks.
"""
from __future__ import annotations

import numpy as np

__all__ = ["TickTiming", "tick_timing"]

_STREAM = 0x7117E5  # the jitter's own stream of the scenario seed


class TickTiming:
    """The steps at which ticks happen and what command each puts on the bus."""

    def __init__(self, ticks: int, h: float, delay_ticks: int, jitter_steps: int, seed: int):
        self.ticks, self.h, self.delay = ticks, h, delay_ticks
        self.jitter_steps = jitter_steps
        self.rng = np.random.default_rng([seed, _STREAM])
        self.n = 0
        self.next_step = self._step_of(0)
        self.pending: np.ndarray | None = None

    def _step_of(self, n: int) -> int:
        late = int(self.rng.integers(0, self.jitter_steps + 1)) if self.jitter_steps else 0
        return n * self.ticks + late

    def take(self, k: int) -> float | None:
        """At step k: the nominal time of the tick due now (and move to the next), else None."""
        if k != self.next_step:
            return None
        t = self.n * self.ticks * self.h
        self.n += 1
        self.next_step = self._step_of(self.n)
        return t

    def applied(self, command: np.ndarray, on_bus: np.ndarray) -> np.ndarray:
        """What goes on the bus at this tick: the command itself, or with a one-tick delay the
        previous tick's (at the first tick, what the bus holds: the start values)."""
        if not self.delay:
            return command
        out = on_bus if self.pending is None else self.pending
        self.pending = command.copy()
        return out


def tick_timing(spec, ticks: int, h: float, seed: int) -> TickTiming | None:
    """The run's TickTiming from a scenario's controller.timing, None when it is ideal."""
    jitter_steps = int(round(spec.jitter_s / h))
    if spec.delay_ticks == 0 and jitter_steps == 0:
        return None
    return TickTiming(ticks, h, spec.delay_ticks, jitter_steps, seed)
