"""The co-simulation master: owns time, steps the FMUs, calls the controller, records.

All values exchanged between FMUs, constant inputs and the controller live in one
float64 "bus". Each FMU's outputs are read straight into its slice of the bus and its
inputs are gathered from bus indices, so a step is a handful of ctypes calls and
`np.take`s with preallocated arrays: no name lookups, no dicts, no allocations.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .controller_api import Controller, ControllerContext, ControllerError
from .fmu import FMUError, FMUInstance
from .recorder import Recorder
from .scenario import Loaded, split_channel


class Interrupted(RuntimeError):
    """A stop was requested (Ctrl-C, SIGTERM): the run ends cleanly, marked interrupted."""


class StopFlag:
    """Set from a signal handler; the stepping loop polls it (signals never unwind
    through HDF5 or ctypes calls, where an exception could be lost or leave a mess)."""

    def __init__(self) -> None:
        self.reason: str | None = None


@dataclass
class _Wiring:
    unit: FMUInstance
    out_names: list[str]
    in_names: list[str]
    in_index: np.ndarray  # bus index of each input's source


class Master:
    """Load and check the plant of a scenario; `run` it with an optional controller."""

    def __init__(self, loaded: Loaded, controller: Controller | None = None):
        self.loaded = loaded
        self.sc = sc = loaded.scenario
        self.controller = controller
        self.units: list[FMUInstance] = []
        try:
            for name in sc.plant.fmus:
                self.units.append(FMUInstance(loaded.fmu_path(name), name))
            self._check_and_wire()
        except BaseException:
            self.close()
            raise

    # ---------------------------------------------------------------- checks
    def _unit(self, name: str) -> FMUInstance:
        for u in self.units:
            if u.name == name:
                return u
        raise FMUError(f"no FMU named '{name}' in plant.fmus")

    def _check_and_wire(self) -> None:
        plant = self.sc.plant
        by = {u.name: u for u in self.units}
        for u in self.units:
            for pname in plant.fmus[u.name].parameters:
                u.require(pname, {"parameter", "input"}, type_=u.var(pname).type)
        ctrl = self.controller
        self.actuators = list(ctrl.actuators) if ctrl else []
        self.measurements = list(ctrl.measurements) if ctrl else []
        driven: dict[str, str] = {}  # input channel -> what drives it
        self.unchecked_units: list[str] = []  # connections where an end declares no unit
        for a, av, b, bv in plant.links:
            src = by[a].require(av, {"output"})
            dst = by[b].require(bv, {"input"})
            if not (src.unit and dst.unit):
                self.unchecked_units.append(f"{a}.{av} -> {b}.{bv}")
            elif src.unit != dst.unit:
                raise FMUError(f"{b} ({by[b].path.name}): variable '{bv}' has unit '{dst.unit}', "
                               f"but {a}.{av} delivers '{src.unit}'")
            driven[f"{b}.{bv}"] = f"{a}.{av}"
        for ch in plant.inputs:
            f, v = split_channel(ch)
            by[f].require(v, {"input"})
            driven[ch] = "plant.inputs"
        for ch in self.actuators:
            f, v = split_channel(ch)
            if f not in by:
                raise FMUError(f"controller actuator {ch}: no FMU named '{f}'")
            by[f].require(v, {"input"})
            if ch in driven:
                raise FMUError(f"controller actuator {ch} is already driven by {driven[ch]}")
            driven[ch] = "controller"
        # An input nothing drives keeps its start value: allowed, and reported in the summary.
        self.undriven = [f"{u.name}.{v.name}" for u in self.units for v in u.variables.values()
                         if v.causality == "input" and f"{u.name}.{v.name}" not in driven]
        for ch in self.measurements:
            f, v = split_channel(ch)
            if f not in by:
                raise FMUError(f"controller measurement {ch}: no FMU named '{f}'")
            by[f].require(v, {"output"})
        for ch in plant.noise:
            f, v = split_channel(ch)
            if f not in by:
                raise FMUError(f"plant.noise: no FMU named '{f}'")
            by[f].require(v, {"output"})
        self.limits = {}
        for key, lim in plant.limits.items():
            f, v = split_channel(lim.channel)
            if f not in by:
                continue  # e.g. the default motor limits on a plant without a motor
            if lim.channel not in self.actuators:
                if by[f].var(v).causality == "input":
                    continue  # an input no controller drives: nothing to enforce
                by[f].require(v, {"output"})
            self.limits[key] = lim
        # ---- bus layout: unit outputs | constant inputs | actuators
        record = plant.record
        if record is None:
            record = [f"{u.name}.{v.name}" for u in self.units for v in u.variables.values()
                      if v.causality == "output" and v.type == "Real"] + self.actuators
        for ch in record:
            f, v = split_channel(ch)
            if f not in by:
                raise FMUError(f"plant.record: no FMU named '{f}'")
            if ch not in self.actuators:
                by[f].require(v, {"output"})
        needed_out: dict[str, list[str]] = {u.name: [] for u in self.units}
        for ch in [f"{a}.{av}" for a, av, _, _ in plant.links] + record + self.measurements + \
                [lim.channel for lim in self.limits.values()]:
            f, v = split_channel(ch)
            if ch not in self.actuators and v not in needed_out[f]:
                needed_out[f].append(v)
        slots: list[str] = []
        for u in self.units:
            slots += [f"{u.name}.{v}" for v in needed_out[u.name]]
        n_out = len(slots)
        slots += list(plant.inputs) + self.actuators
        self.slots = slots
        self.index = {ch: i for i, ch in enumerate(slots)}
        self.bus = np.zeros(len(slots))
        for ch, value in plant.inputs.items():
            self.bus[self.index[ch]] = value
        self.wiring: list[_Wiring] = []
        offset = 0
        for u in self.units:
            outs = needed_out[u.name]
            ins = [ch.partition(".")[2] for ch in driven if ch.partition(".")[0] == u.name]
            src = []
            for v in ins:
                d = driven[f"{u.name}.{v}"]
                src.append(self.index[f"{u.name}.{v}"] if d in ("plant.inputs", "controller")
                           else self.index[d])
            w = _Wiring(u, outs, ins, np.array(src, dtype=np.intp))
            w.out_port = u.real_port(outs, self.bus[offset:offset + len(outs)])
            w.in_port = u.real_port(ins)
            offset += len(outs)
            self.wiring.append(w)
        assert offset == n_out
        self.record = record
        self.record_index = np.array([self.index[c] for c in record], dtype=np.intp)
        self.meas_index = np.array([self.index[c] for c in self.measurements], dtype=np.intp)
        self.act_index = np.array([self.index[c] for c in self.actuators], dtype=np.intp)
        self.noise_std = np.array([plant.noise.get(c, 0.0) for c in self.measurements])
        act_lim = [self.limits.get(k) for k in self.limits if self.limits[k].channel in self.actuators]
        lo = np.full(len(self.actuators), -np.inf)
        hi = np.full(len(self.actuators), np.inf)
        for lim in act_lim:
            j = self.actuators.index(lim.channel)
            lo[j] = -np.inf if lim.min is None else lim.min
            hi[j] = np.inf if lim.max is None else lim.max
        self.act_lo, self.act_hi = lo, hi

    def unit_of(self, channel: str) -> str:
        """The unit an FMU declares for '<fmu>.<variable>' ('' if none)."""
        f, v = split_channel(channel)
        return self._unit(f).var(v).unit or ""

    def units_of_record(self) -> list[tuple[str, str]]:
        return [(ch, self.unit_of(ch)) for ch in self.record]

    # ---------------------------------------------------------------- run
    def initialise(self) -> None:
        for u in self.units:
            u.set_start(self.sc.plant.fmus[u.name].parameters)
            u.initialise(0.0)
        # Outputs computable from start values first, so that an input fed by an FMU later
        # in the order starts from that FMU's initial output rather than from zero...
        for w in self.wiring:
            w.out_port.get()
        # ...then initial values flow along the connections in stepping order.
        for w in self.wiring:
            np.take(self.bus, w.in_index, out=w.in_port.values)
            w.in_port.set()
            w.out_port.get()
        for u in self.units:
            u.exit_initialisation()
        for w in self.wiring:
            w.out_port.get()

    def run(self, recorder: Recorder, progress: Callable[[float], None] | None = None,
            rng: np.random.Generator | None = None, stop: StopFlag | None = None) -> dict:
        """Simulate the scenario's duration; returns counters kept by the master."""
        sc = self.sc
        h = sc.plant.communication_step
        n_steps = int(round(sc.duration / h))
        ticks = int(round(sc.controller.period / h))
        every = sc.output.record_every
        rng = rng or np.random.default_rng(sc.seed)
        ctrl = self.controller
        trace_rows = max(1, int(round(sc.output.flush_every / (h * every))))
        traces = recorder.stream("traces", [("time", "s")] + self.units_of_record(), trace_rows)
        ctl_stream = None
        if ctrl is not None:
            log_ch = list(ctrl.log_channels)
            ch = [("time", "s")]
            ch += [(f"measured.{m}", self.unit_of(m)) for m in self.measurements]
            ch += [(f"command.{a}", self.unit_of(a)) for a in self.actuators]
            ch += [(f"raw_command.{a}", self.unit_of(a)) for a in self.actuators]
            ch += [(n, u) for n, u in log_ch] + [("time_us", "us")]
            ctl_rows = max(1, int(round(sc.output.flush_every / sc.controller.period)))
            ctl_stream = recorder.stream("controller", ch, ctl_rows)
            n_m, n_a, n_l = len(self.measurements), len(self.actuators), len(log_ch)
            y = np.zeros(n_m)
            noise = np.zeros(n_m)
            u_cmd = np.zeros(n_a)
            log = np.zeros(n_l)
            has_noise = bool(np.any(self.noise_std > 0))
            ctrl.reset(ControllerContext(sc.controller.period, 0.0, sc, self.loaded.base_dir, sc.seed))
        self.initialise()
        recorder.start()
        bus, wiring = self.bus, self.wiring
        take = bus.take  # the bound method skips numpy's wrapper layer (~0.6 us a call)
        rec_index, meas_index = self.record_index, self.meas_index
        row = traces.row()
        row[0] = 0.0
        take(rec_index, out=row[1:])
        if traces.commit():
            recorder.flush()
        saturated = 0
        perf = time.perf_counter_ns
        progress_every = max(1, int(round(1.0 / h)))
        stop = stop or StopFlag()
        # A controller may end the run itself (a learning loop that has finished).
        done = (lambda: getattr(ctrl, "finished", False)) if ctrl is not None else (lambda: False)
        poll = max(1, int(round(0.05 / h)))  # look at the stop flag every 50 ms simulated
        for k in range(n_steps):
            t = k * h
            if k % poll == 0 and stop.reason is not None:
                raise Interrupted(stop.reason)
            if ctl_stream is not None and k % ticks == 0:
                if done():
                    break
                take(meas_index, out=y)
                if has_noise:
                    rng.standard_normal(out=noise)
                    y += noise * self.noise_std
                t0 = perf()
                try:
                    ctrl.step(t, y, u_cmd, log)
                except Exception as exc:
                    raise ControllerError(f"controller raised at t={t:.6g} s: "
                                          f"{type(exc).__name__}: {exc}") from exc
                dt_us = (perf() - t0) / 1e3
                crow = ctl_stream.row()
                crow[0] = t
                crow[1:1 + n_m] = y
                crow[1 + n_m + n_a:1 + n_m + 2 * n_a] = u_cmd
                if not np.all(np.isfinite(u_cmd)):
                    raise ControllerError(f"controller returned a non-finite command at t={t:.6g} s")
                clipped = np.clip(u_cmd, self.act_lo, self.act_hi)
                saturated += int(np.count_nonzero(clipped != u_cmd))
                bus[self.act_index] = clipped
                crow[1 + n_m:1 + n_m + n_a] = clipped
                crow[1 + n_m + 2 * n_a:1 + n_m + 2 * n_a + n_l] = log
                crow[-1] = dt_us
                if ctl_stream.commit():
                    ctl_stream.write()
                    recorder.file.flush()
            for w in wiring:
                take(w.in_index, out=w.in_port.values)
                w.in_port.set()
                w.unit.do_step(t, h)
                w.out_port.get()
            if (k + 1) % every == 0:
                row = traces.row()
                row[0] = (k + 1) * h
                take(rec_index, out=row[1:])
                if traces.commit():
                    traces.write()
                    recorder.file.flush()
            if progress is not None and (k + 1) % progress_every == 0:
                progress((k + 1) * h)
        return {"commands_clamped": saturated}

    def close(self) -> None:
        for u in self.units:
            u.close()
        self.units = []
