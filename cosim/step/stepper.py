"""The stepper interface: what runs the communication steps between two Python events.

`Master.run` has one driver loop: before step k it does Python's part (the stop flag, the
bus check, the controller's tick), then hands the steps up to the next such event to the
run's `Stepper`, chosen once per run. Two steppers implement the interface with the
same float operations in the same order, so their traces are bit-identical:

- `PythonStepper` (here): the reference, in Python;
- `icpwb.cosim.step.ckernel.CompiledStepper`: the same steps in C (c/kernel.c).

One step k (time t = k h): heartbeat time; the input signals' samples into the bus; per
FMU in stepping order: heartbeat what = its index, gather its inputs from bus indices,
set them (after the port's preparation: unit conversion, rounding, range checks),
do_step(t, h), get its outputs into the bus; heartbeat what = other; a trace row every
`every` steps; heartbeat steps = k + 1.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from icpwb.cosim.fmi.types import converted

# The heartbeat: 4 floats a supervisor in another process may watch (icpwb.cosim.run.supervisor).
HB_TIME, HB_WHAT, HB_STEPS, HB_PHASE = range(4)
# heartbeat[HB_WHAT] while the controller runs, and while nothing of the plant or the controller does
HB_CONTROLLER, HB_OTHER = -1.0, -2.0


@runtime_checkable
class Stepper(Protocol):
    """Runs communication steps of one Master.run."""

    name: str  # "python" | "compiled": the run file's master_loop
    k_done: int  # after run(): the next step to run; after a failure: the step that failed

    def run(self, k0: int, k1: int) -> tuple[int, bool]:
        """Steps k0..k1-1, stopping early after the step whose trace row fills the trace
        block (the caller writes it): (the next step, the block is full). An FMU failure
        raises FMUStepError with `k_done` at the failing step."""
        ...


class TraceRows:
    """The trace rows of a run: the recorded bus channels, role channels converted, and
    64-bit integer channels (`xcols`, 0-based after time) as the 8 bytes of their xbus
    cells (`xindex`), which the trace stream writes as int64 / uint64."""

    def __init__(self, traces, bus: np.ndarray, rec_index: np.ndarray, rec_cols: np.ndarray,
                 rec_scale: np.ndarray, rec_shift: np.ndarray, xbus: np.ndarray | None = None,
                 xcols: np.ndarray | None = None, xindex: np.ndarray | None = None):
        self.traces, self.take, self.rec_index = traces, bus.take, rec_index
        self.rec_cols, self.rec_scale, self.rec_shift = rec_cols, rec_scale, rec_shift
        self.converted = bool(rec_cols.size)
        empty = np.zeros(0, dtype=np.intp)
        self.xbus = xbus if xbus is not None else np.zeros(max(len(bus), 1), dtype=np.uint64)
        self.xcols = empty if xcols is None else np.asarray(xcols, dtype=np.intp)
        self.xindex = empty if xindex is None else np.asarray(xindex, dtype=np.intp)
        self.exact = bool(self.xcols.size)
        names = list(getattr(traces, "names", []))[1:]  # after time
        self.rec_names = [names[c] if c < len(names) else f"column {c}" for c in rec_cols]

    def record(self, t: float) -> bool:
        """The row at time t; True: the block is full."""
        row = self.traces.row()
        row[0] = t
        self.take(self.rec_index, out=row[1:])
        if self.converted:
            vals = row[1:]
            cols = self.rec_cols
            vals[cols] = converted(vals[cols], self.rec_scale, self.rec_shift, self.rec_names,
                                   "recorded")
        if self.exact:
            row[1:].view(np.uint64)[self.xcols] = self.xbus[self.xindex]
        return self.traces.commit()


class PythonStepper:
    """The reference stepper: each step in Python, through the ports' and FMUs' methods."""

    name = "python"

    def __init__(self, bus: np.ndarray, wiring: list, hb, signals: list[tuple[int, np.ndarray]],
                 rows: TraceRows, every: int, h: float):
        self.bus, self.wiring, self.hb, self.signals = bus, wiring, hb, signals
        self.rows, self.every, self.h = rows, every, h
        self.k_done = 0

    def run(self, k0: int, k1: int) -> tuple[int, bool]:
        bus, hb, h, every, signals = self.bus, self.hb, self.h, self.every, self.signals
        take = bus.take  # the bound method skips numpy's wrapper layer (~0.6 us a call)
        record = self.rows.record
        steps = [(i, w.in_index, w.in_port.values, w.in_port.set, w.unit.do_step, w.out_port.get)
                 for i, w in enumerate(self.wiring)]
        for k in range(k0, k1):
            self.k_done = k
            t = k * h
            hb[HB_TIME] = t
            for idx, samples in signals:  # input signals, sampled before the run
                bus[idx] = samples[k]
            for i, in_index, in_values, set_inputs, do_step, get_outputs in steps:
                hb[HB_WHAT] = i
                take(in_index, out=in_values)
                set_inputs()
                do_step(t, h)
                get_outputs()
            hb[HB_WHAT] = HB_OTHER
            full = (k + 1) % every == 0 and record((k + 1) * h)
            hb[HB_STEPS] = k + 1
            if full:
                self.k_done = k + 1
                return k + 1, True
        self.k_done = k1
        return k1, False
