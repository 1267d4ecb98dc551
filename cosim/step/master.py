"""The co-simulation master: owns time, steps the FMUs, calls the controller, records.

The bus (icpwb.cosim.step.bus) holds every exchanged value. Each FMU's outputs are read straight
into its slice of the bus and its inputs are gathered from bus indices, so a step is a
handful of ctypes calls and `np.take`s with preallocated arrays: no name lookups, no
dicts, no allocations. An FMU whose inputs need more than a copy (unit conversion,
rounding into an Integer) or whose variables are not all Real gets a port group that
does it; a plain FMI 2.0 Real FMU keeps the bare ctypes port. Units converted for the
controller (its `measurement_units`) and for the recorded role channels (ICP in mmHg,
...) are converted here, only where a conversion exists.

`run` has one driver loop: Python's part before a step (stop-flag poll, bus check,
controller tick, progress), then the steps up to the next such event handed to the run's
stepper (icpwb.cosim.step.stepper), chosen once per run: the compiled one
(icpwb.cosim.step.ckernel: same calls, same float operations, bit-identical traces) when
it covers the plant, else the Python reference. `Master(loop=...)`, the scenario's
plant.master or ICPWB_MASTER (auto | compiled | python) chooses; the run file's
`master_loop` (and `master_loop_reason`) says what ran.

The run ends at its duration, when the controller is finished, or when an FMU asks to
terminate (FMUTerminated, from either stepper): the FMUs after it in stepping order
take that step too, its row is recorded, and the run is complete with stop_reason
`fmu_terminated`, `stopped_by` and `stop_time_s` (the time the FMU reached) in the
counters `run` returns (the runner puts them in summary.json and /run_end).

What the run file and the summary should list: `Master.unit_conversions` (one dict per
conversion: where, from, to, units, factor, offset, formula) and
`Master.interface_warnings` (units matched by name only, outputs that cannot be
recorded, ...), besides `undriven` and `unchecked_units`.
"""
from __future__ import annotations

import json
import os
import time
from math import isfinite
from operator import ne
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .bus import layout
from icpwb.cosim.fmi.types import InputPrep as PortPrep
from icpwb.cosim.fmi.types import carry_exact, converted as convert, record_dtype
from icpwb.errors import WorkbenchError
from icpwb.cosim.fmi.fmu import FMUBase, FMUError, FMUStepError, FMUTerminated
from icpwb.cosim.fmi.load import load_fmu
from .interface import check_interface, signal_bus_values
from icpwb.cosim.plugins import Controller, ControllerContext, ControllerError, as_controller
from icpwb.cosim.results.recorder import Recorder
from icpwb.cosim.config.scenario import Loaded, ScenarioError, split_channel
from . import ckernel
from .pacing import Pacer
from .timing import tick_timing
from .stepper import (HB_CONTROLLER, HB_OTHER, HB_PHASE, HB_STEPS, HB_TIME, HB_WHAT, PythonStepper,
                      Stepper, TraceRows)

__all__ = ["HB_CONTROLLER", "HB_OTHER", "HB_PHASE", "HB_STEPS", "HB_TIME", "HB_WHAT", "LOOPS",
           "Interrupted", "Master", "StopFlag"]
LOOPS = ("auto", "compiled", "python")  # Master(loop=...), ICPWB_MASTER


class Interrupted(WorkbenchError, RuntimeError):
    """A stop was requested (Ctrl-C, SIGTERM): the run ends cleanly, marked interrupted."""


class StopFlag:
    """Set from a signal handler; the stepping loop polls it (signals never unwind
    through HDF5 or ctypes calls, where an exception could be lost or leave a mess)."""

    def __init__(self) -> None:
        self.reason: str | None = None


class _Noise:
    """Measurement noise, drawn for a block of ticks at once and scaled by each channel's
    standard deviation: the generator fills a block value after value, so row i holds what
    the i-th tick's own draw would (one call a block instead of two a tick)."""

    def __init__(self, rng: np.random.Generator, std: np.ndarray, ticks: int):
        self.rng, self.std = rng, std
        self.block = np.empty((max(1, min(ticks, 1024)), len(std)))
        self.i = len(self.block)

    def next(self) -> np.ndarray:
        """This tick's noise (a row of the block: read it before the next call)."""
        if self.i == len(self.block):
            self.rng.standard_normal(out=self.block)
            self.block *= self.std
            self.i = 0
        row = self.block[self.i]
        self.i += 1
        return row


class _Wiring:
    def __init__(self, unit: FMUBase, in_index: np.ndarray):
        self.unit, self.in_index = unit, in_index


class Master:
    """Load and check the plant of a scenario; `run` it with an optional controller."""

    def __init__(self, loaded: Loaded, controller: Controller | None = None,
                 paths: dict[str, Path] | None = None, loop: str | None = None):
        """`loop`: auto (the compiled stepping loop when it covers the plant, else Python),
        compiled (or fail), python; default: $ICPWB_MASTER, else auto."""
        self.loop_mode = (loop or loaded.scenario.plant.master or os.environ.get("ICPWB_MASTER")
                          or "auto")
        if self.loop_mode not in LOOPS:
            raise ScenarioError(f"master loop '{self.loop_mode}': expected one of {', '.join(LOOPS)} "
                                f"(argument loop= or ICPWB_MASTER)")
        self.loop_used: str | None = None
        self.loop_reason: str | None = None
        self.loaded = loaded
        self.sc = sc = loaded.scenario
        self.controller = as_controller(controller, "the controller") if controller is not None else None
        self.pacer: Pacer | None = None  # set by run() under plant.pacing: realtime
        self.units: list[FMUBase] = []
        if paths is None:
            from icpwb.cosim.config.plant import fmu_paths  # builds built-in FMUs when needed

            paths = fmu_paths(loaded)
        try:
            for name, spec in sc.plant.fmus.items():
                self.units.append(load_fmu(paths[name], name, spec.interface, spec.solver))
            self._wire()
        except BaseException:
            self.close()
            raise

    def _unit(self, name: str) -> FMUBase:
        for u in self.units:
            if u.name == name:
                return u
        raise ScenarioError(f"no FMU named '{name}' in plant.fmus")

    def _wire(self) -> None:
        plant, ctrl = self.sc.plant, self.controller
        self.actuators = list(ctrl.actuators) if ctrl else []
        self.measurements = list(ctrl.measurements) if ctrl else []
        by = {u.name: u for u in self.units}
        iface = check_interface(by, self.sc, self.actuators, self.measurements,
                                ctrl.measurement_units if ctrl else {})
        self.interface = iface
        self.undriven, self.unchecked_units = iface.undriven, iface.unchecked_units
        self.unit_conversions, self.interface_warnings = iface.conversions, iface.warnings
        self.limits, self.record = iface.limits, iface.record
        bus = layout(list(by), iface.driven, list(plant.inputs), self.actuators, iface.needed,
                     iface.port_keys)
        self.layout, self.slots, self.index = bus, bus.slots, bus.index
        self.bus = np.zeros(len(bus.slots))
        for ch, value in iface.constants.items():
            self.bus[self.index[ch]] = value
        self.xbus = self._xbus(iface)
        for ch in self.actuators:
            self.bus[self.index[ch]] = self._start_of(ch)
        self.wiring: list[_Wiring] = []
        for s in bus.units:
            u = by[s.name]
            w = _Wiring(u, s.in_index)
            w.out_port = u.port(s.outputs, self.bus[s.offset:s.offset + len(s.outputs)],
                                typed=self.xbus[s.offset:s.offset + len(s.outputs)])
            w.in_port = u.port(s.inputs, prep=self._prep(s.name, s.inputs, iface.prep))
            self._carry_exact(w, s)
            self.wiring.append(w)
        self.record_index = bus.indices(self.record)
        self.meas_index = bus.indices(self.measurements)
        self.act_index = bus.indices(self.actuators)
        self.noise_std = np.array([plant.noise.get(c, 0.0) for c in self.measurements])
        mc = iface.measurement_conversions
        self.meas_scale = np.array([mc[c].factor if c in mc else 1.0 for c in self.measurements])
        self.meas_shift = np.array([mc[c].offset if c in mc else 0.0 for c in self.measurements])
        rc = iface.record_conversions
        cols = [j for j, c in enumerate(self.record) if c in rc]
        self.rec_cols = np.array(cols, dtype=np.intp)
        self.rec_scale = np.array([rc[self.record[j]].factor for j in cols])
        self.rec_shift = np.array([rc[self.record[j]].offset for j in cols])
        lo = np.full(len(self.actuators), -np.inf)
        hi = np.full(len(self.actuators), np.inf)
        for lim in self.limits.values():
            if lim.channel in self.actuators:
                j = self.actuators.index(lim.channel)
                lo[j] = -np.inf if lim.min is None else lim.min
                hi[j] = np.inf if lim.max is None else lim.max
        self.act_lo, self.act_hi = lo, hi

    def _xbus(self, iface) -> np.ndarray:
        """The exact side path of 64-bit integers (icpwb.cosim.fmi.types): one raw 8-byte
        cell per bus slot, holding each 64-bit output and constant input exactly."""
        xbus = np.zeros(len(self.slots), dtype=np.uint64)
        for ch, value in iface.exact_constants.items():
            xbus.view(iface.wide[ch])[self.index[ch]] = value
        return xbus

    def _carry_exact(self, w: _Wiring, s) -> None:
        """Unit s's 64-bit ports on the exact side path: inputs fed by a constant or a
        64-bit output of their type copy its cell; outputs that something reads as a
        float64 are checked against 2**53 (naming what reads them), the others are not."""
        iface = self.interface
        if not iface.wide:
            return
        outs = [f"{s.name}.{v}" for v in s.outputs]
        carry_exact(w.out_port, self.xbus,
                    np.array([-1 if ch in iface.float_uses else self.index[ch] for ch in outs], dtype=np.int64),
                    [iface.float_uses.get(ch) for ch in outs], inputs=False)
        ins = [f"{s.name}.{v}" for v in s.inputs]
        carry_exact(w.in_port, self.xbus,
                    np.array([s.in_index[j] if ch in iface.exact_inputs else -1 for j, ch in enumerate(ins)],
                             dtype=np.int64))

    def _exact_records(self) -> tuple[list[int], list[int]]:
        """(column after time, bus index) of each recorded 64-bit integer channel, written
        from its xbus cell (the role channels converted to their unit are floats)."""
        iface = self.interface
        cols = [j for j, ch in enumerate(self.record)
                if ch in iface.wide and ch not in iface.record_conversions]
        return cols, [self.index[self.record[j]] for j in cols]

    def _start_of(self, channel: str) -> float:
        """An actuated input's value until the controller commands it: the scenario's
        start value, else the FMU's, else 0 (a heart rate of 0 would stop a phantom's
        beat before the first tick)."""
        f, v = split_channel(channel)
        value = self.sc.plant.fmus[f].parameters.get(v, self._unit(f).var(v).start)
        try:
            return float(value)
        except (TypeError, ValueError):  # none, or not a number (a Boolean's "true")
            return 0.0

    @staticmethod
    def _prep(unit: str, inputs: list[str], prep: dict) -> PortPrep | None:
        """The port preparation of one FMU's inputs (None: a plain copy)."""
        chans = [f"{unit}.{v}" for v in inputs]
        if not any(c in prep for c in chans):
            return None
        out = PortPrep()
        scale = np.array([prep[c].scale if c in prep else 1.0 for c in chans])
        shift = np.array([prep[c].shift if c in prep else 0.0 for c in chans])
        if np.any(scale != 1.0) or np.any(shift != 0.0):
            out.scale, out.shift = scale, shift
        for mode in ("nearest", "floor", "ceil", "truncate"):
            idx = [j for j, c in enumerate(chans) if c in prep and prep[c].round == mode]
            if idx:
                out.rounding.append((mode, np.array(idx, dtype=np.intp)))
        ranges: dict[tuple, list[int]] = {}
        for j, c in enumerate(chans):
            if c in prep and prep[c].range is not None:
                ranges.setdefault(prep[c].range, []).append(j)
        for (lo, hi), idx in ranges.items():
            out.checked.append((np.array(idx, dtype=np.intp), float(lo), float(hi),
                                [chans[j] for j in idx]))
        return out

    def unit_of(self, channel: str) -> str:
        """The unit an FMU declares for '<fmu>.<variable>' ('' if none)."""
        f, v = split_channel(channel)
        return self._unit(f).var(v).unit or ""

    def units_of_record(self) -> list[tuple[str, str]]:
        """(channel, unit) of each recorded trace: the role's unit for a converted role
        channel, the FMU's otherwise."""
        units = self.interface.record_units
        return [(ch, units.get(ch, self.unit_of(ch))) for ch in self.record]

    def _describe_traces(self, traces) -> None:
        """Attributes of the trace datasets the recorder does not know: CF's long_name
        (the FMU variable's description), the FMI type of non-Real outputs, the FMU's own
        unit and the formula of converted role channels."""
        iface = self.interface
        for ch, ds in zip(self.record, traces.datasets[1:]):
            f, v = split_channel(ch)
            said = self._unit(f).var(v).description
            if said:
                ds.attrs["long_name"] = said
            typ = iface.record_types.get(ch)
            if typ and typ not in ("Real", "Float64"):
                ds.attrs["fmi_type"] = typ
            conv = iface.record_conversions.get(ch)
            if conv is not None:
                ds.attrs["fmu_unit"] = conv.src
                ds.attrs["conversion"] = conv.describe()

    def _record_channels(self) -> list[tuple]:
        """(name, unit[, dtype]) of /traces: non-Real outputs keep their integer or
        boolean dtype."""
        out: list[tuple] = [("time", "s")]
        for ch, unit in self.units_of_record():
            if ch in self.actuators:
                out.append((ch, unit))
                continue
            f, v = split_channel(ch)
            dt = record_dtype(self._unit(f).var(v))
            out.append((ch, unit) if dt == "f8" else (ch, unit, dt))
        return out

    def non_finite(self) -> str | None:
        """The first FMU output on the bus that is NaN or infinite, named, or None."""
        finite = np.isfinite(self.bus[:self.layout.n_outputs])
        if finite.all():  # the usual answer, without building the index list
            return None
        bad = np.flatnonzero(~finite)
        ch = self.slots[int(bad[0])]
        return f"FMU {split_channel(ch)[0]} output {ch} is {self.bus[bad[0]]}"

    def run(self, recorder: Recorder, progress: Callable[[float], None] | None = None,
            rng: np.random.Generator | None = None, stop: StopFlag | None = None,
            heartbeat=None) -> dict:
        """Simulate the scenario's duration; returns counters kept by the master.

        `heartbeat` (4 writable floats, e.g. shared memory a supervisor watches) gets the
        simulated time of the step in progress, what runs (the FMU's index in stepping
        order, HB_CONTROLLER, HB_OTHER), the number of finished steps and the phase.
        """
        sc = self.sc
        h = sc.plant.communication_step
        n_steps = int(round(sc.duration / h))
        ticks = int(round(sc.controller.period / h))
        every = sc.output.record_every
        rng = rng or np.random.default_rng(sc.seed)
        hb = heartbeat if heartbeat is not None else [0.0] * 4
        hb[HB_WHAT], hb[HB_PHASE] = HB_OTHER, 0.0
        ctrl = self.controller
        timing = tick_timing(sc.controller.timing, ticks, h, sc.seed) if ctrl is not None else None
        trace_rows = max(1, int(round(sc.output.flush_every / (h * every))))
        xcols, xindex = self._exact_records()
        traces = recorder.stream("traces", self._record_channels(), trace_rows,
                                 bits=[self.record[j] for j in xcols])
        self._describe_traces(traces)
        if self.unit_conversions:  # root attributes can still be written before start()
            recorder.file.attrs["unit_conversions"] = json.dumps(self.unit_conversions)
        ctl_stream = None
        if ctrl is not None:
            log_ch = list(ctrl.log_channels)
            ch = [("time", "s")]
            ch += [(f"measured.{m}", self.interface.measurement_units.get(m, self.unit_of(m)))
                   for m in self.measurements]
            ch += [(f"command.{a}", self.unit_of(a)) for a in self.actuators]
            ch += [(f"raw_command.{a}", self.unit_of(a)) for a in self.actuators]
            ch += [(n, u) for n, u in log_ch] + [("time_us", "us")]
            ctl_rows = max(1, int(round(sc.output.flush_every / sc.controller.period)))
            ctl_stream = recorder.stream("controller", ch, ctl_rows)
            n_m, n_a, n_l = len(self.measurements), len(self.actuators), len(log_ch)
            y = np.zeros(n_m)
            u_cmd = self.bus[self.act_index].copy()  # a command not written holds its start
            log = np.zeros(n_l)
            has_noise = bool(np.any(self.noise_std > 0))
            converted = bool(self.interface.measurement_conversions)
            m_scale, m_shift = self.meas_scale, self.meas_shift
            act_lo, act_hi, act_index = self.act_lo, self.act_hi, self.act_index
            clipped = np.empty(n_a)
            next_noise = _Noise(rng, self.noise_std, n_steps // ticks + 1).next
            # the controller row: time, measured, command (clipped), raw command, log, tick time
            c_y, c_cmd = slice(1, 1 + n_m), slice(1 + n_m, 1 + n_m + n_a)
            c_raw, c_log = slice(1 + n_m + n_a, 1 + n_m + 2 * n_a), slice(1 + n_m + 2 * n_a, 1 + n_m + 2 * n_a + n_l)
            # One actuator without tick timing (the usual case): its command as a Python
            # float, clipped as ndarray.clip does (x > lo ? x : lo, then v < hi ? v : hi).
            single = n_a == 1 and timing is None
            if single:
                a_bus, a_lo, a_hi, a_raw = int(act_index[0]), float(act_lo[0]), float(act_hi[0]), 1 + n_m + n_a
            hb[HB_WHAT] = HB_CONTROLLER
            ctrl.reset(ControllerContext(sc.controller.period, 0.0, sc.seed))
            ctrl.open_results(recorder)  # tables must exist before the file goes SWMR
            hb[HB_WHAT] = HB_OTHER
        signals = self._signals(recorder, n_steps, h, every)
        pacer = self.pacer = self._pacer(recorder, h)
        for idx, samples in signals:
            self.bus[idx] = samples[0]
        self._initialise(hb)
        rows = TraceRows(traces, self.bus, self.record_index, self.rec_cols, self.rec_scale, self.rec_shift,
                         self.xbus, xcols, xindex)
        stepper = self._stepper(recorder, hb, signals, rows, every, h)
        self.loop_used = stepper.name
        recorder.start()
        bus = self.bus
        take = bus.take  # the bound method skips numpy's wrapper layer (~0.6 us a call)
        meas_index = self.meas_index
        if rows.record(0.0):
            recorder.flush()
        saturated = 0
        perf = time.perf_counter_ns
        progress_every = max(1, int(round(1.0 / h)))
        stop = stop or StopFlag()
        poll = max(1, int(round(0.05 / h)))  # look at the stop flag every 50 ms simulated
        hb[HB_PHASE] = 1.0

        def tick(t: float) -> None:
            """One controller tick at time t: measure, step the controller, command."""
            nonlocal saturated
            take(meas_index, out=y)
            if converted:
                y[:] = convert(y, m_scale, m_shift, self.measurements, "measurement")
            if has_noise:
                np.add(y, next_noise(), out=y)
            hb[HB_WHAT] = HB_CONTROLLER
            t0 = perf()
            try:
                returned = ctrl.step(t, y, u_cmd, log)
            except Exception as exc:
                raise ControllerError(f"controller raised at t={t:.6g} s: "
                                      f"{type(exc).__name__}: {exc}") from exc
            dt_us = (perf() - t0) / 1e3
            if returned is not None:
                raise ControllerError(f"controller step returned {type(returned).__name__} "
                                      f"at t={t:.6g} s: it must write its commands "
                                      f"into u and return None")
            crow = ctl_stream.row()
            crow[0] = t
            crow[c_y] = y
            if single:
                c = u_cmd.item(0)
                if not isfinite(c):
                    raise ControllerError(f"controller returned a non-finite command at t={t:.6g} s")
                v = c if c > a_lo else a_lo
                v = v if v < a_hi else a_hi
                if v != c:
                    saturated += 1
                bus[a_bus] = v
                crow[a_raw] = c
                crow[a_raw - 1] = v
            else:
                crow[c_raw] = u_cmd
                # A handful of actuators: Python floats are cheaper than numpy reductions here.
                cmd = u_cmd.tolist()
                if not all(map(isfinite, cmd)):
                    raise ControllerError(f"controller returned a non-finite command at t={t:.6g} s")
                u_cmd.clip(act_lo, act_hi, out=clipped)
                kept = clipped.tolist()
                if kept != cmd:
                    saturated += sum(map(ne, kept, cmd))
                bus[act_index] = clipped if timing is None else timing.applied(clipped, bus[act_index])
                crow[c_cmd] = clipped
            crow[c_log] = log
            crow[-1] = dt_us
            if ctl_stream.commit():
                hb[HB_WHAT] = HB_OTHER
                ctl_stream.write()
                recorder.file.flush()

        def events(k: int) -> bool:
            """Python's part before step k: the stop flag and the bus checked every 50 ms
            simulated, the controller's tick. False: the controller ended the run."""
            t = k * h
            hb[HB_TIME] = t
            if k % poll == 0:
                if stop.reason is not None:
                    raise Interrupted(stop.reason)
                bad = self.non_finite()
                if bad is not None:
                    raise FMUStepError(f"{bad} by t={t:.6g} s")
            if ctl_stream is not None and timing is not None:
                return timed_tick(k)
            if ctl_stream is not None and k % ticks == 0:
                if ctrl.finished:  # a controller may end the run (learning is done)
                    return False
                tick(t)
            return True

        def timed_tick(k: int) -> bool:
            """events' tick under controller.timing (icpwb.cosim.step.timing)."""
            if k != timing.next_step:
                return True
            if ctrl.finished:
                return False
            tick(timing.take(k))
            return True

        # The one driver: Python's events, then the steps up to the next one (stop-flag
        # poll, controller tick, progress, a full trace block) in one stepper call.
        k = 0
        stop_reason, terminated = "duration", None
        try:
            while k < n_steps:
                if pacer is not None:
                    pacer.wait(k, h)
                if not events(k):
                    stop_reason = "controller_finished"
                    break
                end = min(n_steps, (k // poll + 1) * poll)
                if ctl_stream is not None:
                    end = min(end, (k // ticks + 1) * ticks if timing is None else timing.next_step)
                if pacer is not None:
                    end = min(end, pacer.next_tick(k))
                if progress is not None:
                    end = min(end, (k // progress_every + 1) * progress_every)
                k, full = stepper.run(k, end)
                if full:
                    traces.write()
                    recorder.file.flush()
                if progress is not None and k % progress_every == 0:
                    progress(k * h)
        except FMUTerminated as exc:
            stop_reason, terminated = "fmu_terminated", exc
            k = self._finish_terminated_step(exc, stepper.k_done, h, hb)
            if rows.record(k * h):
                traces.write()
                recorder.file.flush()
        except FMUStepError as exc:
            raise self._blame(exc, int(hb[HB_WHAT]), stepper.k_done * h) from None
        if pacer is not None:
            pacer.finish(k)
        hb[HB_WHAT], hb[HB_PHASE] = HB_OTHER, 2.0
        bad = self.non_finite()
        if bad is not None:
            raise FMUStepError(f"{bad} at the end of the run")
        out = {"commands_clamped": saturated, "master_loop": self.loop_used, "stop_reason": stop_reason,
               "stop_time_s": k * h}
        if terminated is not None:
            out |= {"stop_time_s": terminated.time, "stopped_by": terminated.unit,
                    "stop_message": str(terminated)}
        if self.loop_reason:
            out["master_loop_reason"] = self.loop_reason
        return out

    def _pacer(self, recorder: Recorder, h: float) -> Pacer | None:
        """The run's wall-clock pacing (None under plant.pacing: none): a tick every
        controller.period of wall time, each tick's lateness in the /pacing stream."""
        plant, period = self.sc.plant, self.sc.controller.period
        if plant.pacing != "realtime":
            return None
        recorder.file.require_group("pacing")
        rows = max(1, int(round(self.sc.output.flush_every / period)))
        stream = recorder.stream("pacing", [("time", "s"), ("lateness_us", "us"), ("overrun", "1")],
                                 rows)

        def record(t: float, late_us: float, overrun: bool) -> None:
            row = stream.row()
            row[0], row[1], row[2] = t, late_us, overrun
            if stream.commit():
                stream.write()

        ticks = max(1, int(round(period / h)))  # without a controller, period may be under h
        return Pacer(ticks * h, ticks, plant.max_lateness_ms, record)

    def _finish_terminated_step(self, exc: FMUTerminated, k: int, h: float, hb) -> int:
        """FMU `exc.unit` asked to terminate in step k: its outputs are read, the FMUs after
        it in stepping order take step k as the steppers do, so that the plant's last row
        (at (k + 1) h, returned as k + 1) is one instant; then the run ends there."""
        names = [w.unit.name for w in self.wiring]
        i = names.index(exc.unit)
        t = k * h
        hb[HB_WHAT] = i
        self.wiring[i].out_port.get()
        for j in range(i + 1, len(self.wiring)):
            w = self.wiring[j]
            hb[HB_WHAT] = j
            np.take(self.bus, w.in_index, out=w.in_port.values)
            w.in_port.set()
            try:
                w.unit.do_step(t, h)
            except FMUTerminated:
                pass  # it ends too, at the same step: the first request is the reason
            except FMUStepError as err:
                raise self._blame(err, j, t) from None
            w.out_port.get()
        hb[HB_WHAT], hb[HB_STEPS] = HB_OTHER, k + 1
        return k + 1

    def _stepper(self, recorder: Recorder, hb, signals, rows: TraceRows, every: int, h: float) -> Stepper:
        """The stepper of this run: compiled unless the loop mode says python or the kernel
        cannot step this plant (why: `loop_reason`). The run file's root attributes
        `master_loop` and `master_loop_reason` record the choice."""
        self.loop_reason = None
        args = (self.bus, self.wiring, hb, signals, rows, every, h)
        stepper: Stepper | None = None
        if self.loop_mode == "python":
            self.loop_reason = "python loop requested"
        else:
            try:
                stepper = ckernel.CompiledStepper(*args)
            except ckernel.Unsupported as exc:
                if self.loop_mode == "compiled":
                    raise FMUError(f"the compiled master loop cannot run this plant: {exc}") from None
                self.loop_reason = str(exc)
        if stepper is None:
            stepper = PythonStepper(*args)
        attrs = recorder.file.attrs  # root attributes: still writable before start()
        attrs["master_loop"] = stepper.name
        if self.loop_reason:
            attrs["master_loop_reason"] = self.loop_reason
        return stepper

    def _signals(self, recorder: Recorder, n_steps: int, h: float,
                 every: int) -> list[tuple[int, np.ndarray]]:
        """(bus index, value at each communication point) of every input signal; the
        values at the trace times go to the run file's /signals (before it goes SWMR)."""
        from icpwb.cosim.config.signals import record_inputs, sample_inputs

        inputs = self.sc.plant.inputs
        t = np.arange(n_steps + 1) * h
        samples = sample_inputs(inputs, t, self.sc.seed, self.loaded.base_dir)
        for ch, var in self.interface.signal_vars.items():  # Integer, Boolean, Enumeration inputs
            samples[ch] = signal_bus_values(ch, var, samples[ch], t)
        record_inputs(recorder.file, inputs, {ch: v[::every] for ch, v in samples.items()},
                      t[::every], {ch: self.unit_of(ch) for ch in samples})
        return [(self.index[ch], values) for ch, values in samples.items()]

    def _initialise(self, hb) -> None:
        try:
            self._initialise_units(hb)
        except FMUStepError as exc:  # a failed get or set (an Int64 beyond 2**53): say when
            if " t=" in str(exc):
                raise
            raise FMUStepError(f"{exc} (while initialising, at t=0 s)") from None

    def _initialise_units(self, hb) -> None:
        for i, u in enumerate(self.units):
            hb[HB_WHAT] = i
            u.set_start(self.sc.plant.fmus[u.name].parameters)
            u.initialise(0.0)
        # Outputs computable from start values first, so that an input fed by an FMU later
        # in the order starts from that FMU's initial output rather than from zero...
        for i, w in enumerate(self.wiring):
            hb[HB_WHAT] = i
            w.out_port.get()
        # ...then initial values flow along the connections in stepping order.
        for i, w in enumerate(self.wiring):
            hb[HB_WHAT] = i
            np.take(self.bus, w.in_index, out=w.in_port.values)
            w.in_port.set()
            w.out_port.get()
        for i, u in enumerate(self.units):
            hb[HB_WHAT] = i
            u.exit_initialisation()
        for i, w in enumerate(self.wiring):
            hb[HB_WHAT] = i
            w.out_port.get()
        hb[HB_WHAT] = HB_OTHER

    def initialise(self) -> None:
        self._initialise([0.0] * 4)

    def _blame(self, exc: FMUStepError, which: int, t: float) -> FMUStepError:
        """An FMU that failed on a non-finite input is the victim: name the producer."""
        if 0 <= which < len(self.wiring):
            w = self.wiring[which]
            vals = self.bus[w.in_index]
            bad = np.flatnonzero(~np.isfinite(vals))
            if bad.size:
                src = self.slots[int(w.in_index[bad[0]])]
                return FMUStepError(f"{src} is {vals[bad[0]]} at t={t:.6g} s (produced by "
                                    f"{split_channel(src)[0]}, fed to {w.unit.name}); "
                                    f"{w.unit.name} then failed: {exc}")
        if " t=" not in str(exc):  # a failed get or set: say when (doStep failures do)
            return FMUStepError(f"{exc} (in the communication step from t={t:.6g} s)")
        return exc

    def close(self) -> None:
        for u in self.units:
            u.close()
        self.units = []
