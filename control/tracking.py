"""The tracking layer as one controller: a reference stage and an inner strategy.

Every tick the controller reads the measured motor position and ECG. The reference
stage (`PulseReference`) detects QRS complexes and runs the pulse reference: a new pulse
starts on a detection only once the previous pulse has ended; in between, the baseline.
The strategy turns the reference into the motor current:
  * `PIDStrategy`: the PID baseline;
  * `MPCStrategy`: the MPC with a plain state observer and the identified nominal input
    bias, fixed (no disturbance model);
  * `OffsetFreeStrategy`: the MPC with the disturbance observer, whose estimates of the
    last beat (indexed by beat phase, time since the trigger over the RR estimate, and
    resampled when the RR estimate changes) are fed into the next beat's predictions,
    d_hat(k+i-T).
The pulse keeps its timings in seconds after the trigger (`timing="seconds"`, the
paper's), or scales them with the RR estimate (`timing="rr"`: the timings hold at
`rr_ref_s` and stretch or shrink with the beat, frozen over each pulse at its trigger).
Both MPCs work in the identified model's deviation variables (about its operating
point, if it has one) and keep their plan above a `Floor`. A learning loop can change
the pulse shape of a `LearnableTrackingController` between beats (`request_shape`):
the strategy hears of it at the trigger that starts the new pulse (`new_shape`: the
floor follows the trough, the memory is reshaped), and the loop is told about each
completed beat through `on_period`.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from icpwb.cosim.plugins import Controller

from .model import IdentifiedModel
from .mpc import CondensedMPC, Limits
from .observer import DisturbanceMemory, DisturbanceModel, Observer, StateObserver, detectability
from .pid import PID, damped_integrator, simc_tuning
from .reference import PulseShape
from .trigger import QRSDetector


@dataclass
class Period:
    """What the learning layer is told at each trigger about the beat that just ended."""

    index: int
    start_s: float
    end_s: float
    shape: PulseShape
    convergence_mm: float  # max |d'_k - d_k| over the beat (inf until two beats are stored)


# --------------------------------------------------------------------- reference stage
class PulseReference:
    """QRS trigger -> pulse of the current shape, its preview over the horizon, and the
    beat bookkeeping (pending shape, `on_period`). `new_period` is called when a beat
    ends and returns its convergence measure [mm] for `Period`; `new_shape(old, new)`
    when a pending shape takes over."""

    def __init__(self, shape: PulseShape, dt: float, horizon: int,
                 new_period: Callable[[float | None], float] = lambda rr: float("nan"),
                 new_shape: Callable[[PulseShape, PulseShape], None] = lambda old, new: None,
                 timing: str = "seconds", rr_ref_s: float = 1.0):
        if timing not in ("seconds", "rr"):
            raise ValueError(f"pulse timing must be 'seconds' or 'rr', got '{timing}'")
        if not rr_ref_s > 0.0:
            raise ValueError(f"rr_ref_s must be > 0, got {rr_ref_s}")
        self.shape, self.dt, self.N, self.new_period = shape, dt, horizon, new_period
        self.new_shape = new_shape
        self.timing, self.rr_ref_s = timing, rr_ref_s
        self.pending: PulseShape | None = None
        self.on_period: Callable[[Period], None] | None = None
        self._r = np.zeros(horizon)
        self._tab_shape, self._tab_stretch = None, None
        self._wrap_tab, self._wrap_shape, self._wrap_stretch, self._wrap_rr = np.zeros(0), None, None, None
        # `preview_less`'s tables less an offset: (source table, offset, difference) for
        # the pulse table, the wrapped table and the flat baseline
        self._less: dict[str, tuple] = {}
        self.reset()

    def reset(self) -> None:
        self.qrs = QRSDetector(fs=1.0 / self.dt)
        self.k = -1
        self.k_trig: int | None = None
        self.beats = 0
        self.triggers_ignored = 0
        self.stretch = 1.0  # pulse time / shape time of the running pulse (timing="rr")

    def update(self, t: float, ecg: float) -> tuple[bool, int]:
        """One tick: (QRS detected, ticks since the running pulse's trigger or -1)."""
        self.k += 1
        trig = self.qrs.update(ecg)
        if trig:
            self._trigger(t)
        return trig, -1 if self.k_trig is None else self.k - self.k_trig

    def _trigger(self, t: float) -> None:
        if self.k_trig is not None and (self.k - self.k_trig) * self.dt < self.shape.length_s * self.stretch:
            self.triggers_ignored += 1  # a pulse is still running: no new pulse
            return
        rr = self.qrs.rr_s
        if self.k_trig is not None:
            conv = self.new_period(rr)
            if self.on_period is not None:
                self.on_period(Period(self.beats, self.k_trig * self.dt, t, self.shape, conv))
        if self.pending is not None:
            if self.pending != self.shape:
                self.new_shape(self.shape, self.pending)
            self.shape, self.pending = self.pending, None
        self.k_trig = self.k
        self.beats += 1
        if self.timing == "rr" and rr is not None:
            self.stretch = rr / self.rr_ref_s

    def _tables(self) -> tuple[list[float], np.ndarray]:
        """The running pulse at every tick since its trigger, as `now` (scalar) and
        `preview` (vectorised) compute it, the same float operations: a tick reads a
        table instead of interpolating. Rebuilt when the shape or the stretch changes."""
        if self.shape is not self._tab_shape or self.stretch != self._tab_stretch:
            n = int(np.ceil(self.shape.length_s * self.stretch / self.dt)) + self.N + 2
            ahead = np.arange(n) * self.dt
            if self.stretch != 1.0:
                ahead /= self.stretch
            self._now_tab = [self.shape.position(float(a)) for a in ahead]
            self._prev_tab = self.shape.position(ahead)
            self._tab_shape, self._tab_stretch = self.shape, self.stretch
        return self._now_tab, self._prev_tab

    def now(self, phase: int) -> float:
        if phase < 0:
            return self.shape.baseline_mm
        tab = self._tables()[0]
        return tab[phase] if phase < len(tab) else self.shape.baseline_mm

    def preview(self, phase: int) -> np.ndarray:
        """r_{k+1..k+N}: the current pulse, then the next one expected after one RR interval."""
        if phase < 0:
            self._r[:] = self.shape.baseline_mm
            return self._r
        rr = self.qrs.rr_s
        wraps = rr is not None and rr > self.shape.length_s * self.stretch
        if not (wraps and (phase + self.N) * self.dt >= rr):  # the horizon stays in this beat
            tab = self._tables()[1]
            if phase + self.N < len(tab):
                self._r[:] = tab[phase + 1:phase + self.N + 1]
            else:  # the table runs N ticks past the pulse: all of it is baseline
                self._r[:] = self.shape.baseline_mm
            return self._r
        self._r[:] = self._wrapped(rr, phase + self.N + 1)[phase + 1:phase + self.N + 1]
        return self._r

    def preview_less(self, phase: int, offset: float) -> np.ndarray:
        """`preview(phase) - offset` (the reference in an MPC's deviation variables), the
        same float operations, as a read-only view of a table kept per source table and
        offset: a tick subtracts nothing."""
        N = self.N
        if phase >= 0:
            rr = self.qrs.rr_s
            wraps = rr is not None and rr > self.shape.length_s * self.stretch
            if wraps and (phase + N) * self.dt >= rr:
                return self._less_of("wrap", self._wrapped(rr, phase + N + 1), offset)[phase + 1:phase + N + 1]
            tab = self._tables()[1]
            if phase + N < len(tab):
                return self._less_of("pulse", tab, offset)[phase + 1:phase + N + 1]
        key = self.shape.baseline_mm
        got = self._less.get("flat")
        if got is None or got[0] != key or got[1] != offset:
            flat = np.full(N, key)
            got = self._less["flat"] = (key, offset, self._frozen(np.subtract(flat, offset)))
        return got[2]

    def _less_of(self, slot: str, tab: np.ndarray, offset: float) -> np.ndarray:
        got = self._less.get(slot)
        if got is None or got[0] is not tab or got[1] != offset:
            got = self._less[slot] = (tab, offset, self._frozen(np.subtract(tab, offset)))
        return got[2]

    @staticmethod
    def _frozen(a: np.ndarray) -> np.ndarray:
        a.flags.writeable = False  # handed out as views: a write would change later ticks
        return a

    def _wrapped(self, rr: float, n: int) -> np.ndarray:
        """The reference at ticks 0..n-1 since the trigger when the horizon reaches one RR
        interval on (the next pulse is expected there), as a tick would compute it, the
        same float operations: kept per shape, stretch and RR estimate, grown for later
        phases (a missed trigger)."""
        tab = self._wrap_tab
        if (self.shape is not self._wrap_shape or self.stretch != self._wrap_stretch
                or rr != self._wrap_rr or n > len(tab)):
            ahead = np.arange(max(n + self.N, 2 * len(tab) if n > len(tab) else 0)) * self.dt
            ahead = np.where(ahead >= rr, ahead - rr, ahead)
            if self.stretch != 1.0:
                ahead /= self.stretch
            tab = self._wrap_tab = self.shape.position(ahead)
            self._wrap_shape, self._wrap_stretch, self._wrap_rr = self.shape, self.stretch, rr
        return tab

    def period_ticks(self) -> int | None:
        """The expected beat length in ticks (None while there is no RR estimate)."""
        rr = self.qrs.rr_s
        return None if rr is None else int(round(rr / self.dt))


# --------------------------------------------------------------------------- strategies
class Strategy:
    """Reference -> current; the defaults are those of a strategy without disturbance
    estimate or memory."""

    kind = ""
    d_unit = "A"  # of the logged d_hat
    d_hat = 0.0  # the logged disturbance estimate
    convergence_mm = float("inf")  # of the disturbance memory (inf: none yet)

    def reset(self, baseline_mm: float) -> None:
        raise NotImplementedError

    def command(self, pos: float, phase: int, r_now: float,
                ref: PulseReference) -> tuple[float, int]:
        """(current, QP status) for this tick; the strategy's observer sees `pos`."""
        raise NotImplementedError

    def new_period(self, rr_s: float | None) -> float:
        """A beat ended (`rr_s`: the RR estimate of the next): its convergence measure
        [mm] (nan: no memory)."""
        return float("nan")

    def new_shape(self, old: PulseShape, new: PulseShape) -> None:
        """The next pulse has a new shape."""

    def summary(self) -> dict:
        return {}


class PIDStrategy(Strategy):
    """The PID baseline, SIMC-tuned on the identified model."""

    kind = "pid"

    def __init__(self, model: IdentifiedModel, dt: float, tau_c: float = 0.1,
                 u_limits: tuple[float, float] = Limits().u):
        if model.a is not None and model.b is not None:
            a, b, k = model.a, model.b, model.k or 0.0
        else:
            (a, b), k = damped_integrator(model.A, model.B.ravel(), dt), 0.0
        self.gains = simc_tuning(a, b, dt, tau_c, k)
        self.pid = PID(self.gains, dt, u_limits)

    def reset(self, baseline_mm: float) -> None:
        self.pid.reset()

    def command(self, pos, phase, r_now, ref):
        return self.pid.step(r_now, pos), 1


@dataclass(frozen=True)
class Floor:
    """How low the MPC's plan may take the piston (a soft constraint, like the position
    limit): `undershoot_mm` below the pulse's trough (None: only the position limit), and
    for the position `lead_s` ahead at the predicted speed, y + lead_s v, a braking
    distance: the piston does not coast through it after a fast fall."""

    undershoot_mm: float | None = None
    lead_s: float = 0.0

    def at(self, trough_mm: float) -> float | None:
        return None if self.undershoot_mm is None else trough_mm - self.undershoot_mm


class _DeviationMPC(Strategy):
    """The condensed MPC on the identified model, in the model's deviation variables:
    position, reference and limits less the operating point's position, current less its
    holding current (both zero for a model without an operating point)."""

    def __init__(self, model: IdentifiedModel, horizon: int, limits: Limits, solver: str,
                 floor: Floor, trough_mm: float):
        self.y_op, self.u_op = model.op_position_mm, model.op_current_a
        self.limits, self.floor = limits, floor
        shifted = Limits(pos=tuple(v - self.y_op for v in limits.pos), vel=limits.vel,
                         u=tuple(v - self.u_op for v in limits.u))
        self.mpc = CondensedMPC(model.A, model.B.ravel(), horizon, shifted, solver=solver,
                                lead_s=floor.lead_s)
        self.set_floor(floor.at(trough_mm))

    def set_floor(self, floor_mm: float | None) -> None:
        """The lowest position the plan may reach (None: the position limit)."""
        lo = self.limits.pos[0] if floor_mm is None else max(self.limits.pos[0], floor_mm)
        self.mpc.limits = replace(self.mpc.limits, pos=(lo - self.y_op, self.mpc.limits.pos[1]))

    def new_shape(self, old: PulseShape, new: PulseShape) -> None:
        self.set_floor(self.floor.at(new.trough_mm))

    def preview(self, ref: PulseReference, phase: int) -> np.ndarray:
        """The reference over the horizon less the operating point (read-only)."""
        return ref.preview_less(phase, self.y_op)

    def x0(self, baseline_mm: float) -> np.ndarray:
        return np.array([baseline_mm - self.y_op, 0.0])


class MPCStrategy(_DeviationMPC):
    """The MPC with a state observer and the identified nominal input bias, fixed."""

    kind = "mpc"

    def __init__(self, model: IdentifiedModel, baseline_mm: float, horizon: int = 15,
                 limits: Limits = Limits(), state_poles: Sequence[float] = (0.5, 0.55),
                 solver: str = "daqp", floor: Floor = Floor(), trough_mm: float | None = None):
        super().__init__(model, horizon, limits, solver, floor,
                         baseline_mm if trough_mm is None else trough_mm)
        bias = model.bias_at(baseline_mm)
        self.obs = StateObserver(model.A, model.B.ravel(), model.C.ravel(), state_poles, bias)
        d = np.full(horizon, bias)  # the bias over the horizon: its effect is constant
        self._w = (self.mpc.gam_p @ d, self.mpc.gam_v @ d)

    def reset(self, baseline_mm: float) -> None:
        self.obs.reset(self.x0(baseline_mm))

    def command(self, pos, phase, r_now, ref):
        du, status = self.mpc.solve(self.obs.x, self.preview(ref, phase), *self._w)
        self.obs.update(du, pos - self.y_op)
        return du + self.u_op, status

    def summary(self) -> dict:
        return {"qp_failures": self.mpc.failures, "qp_timing_us": self.mpc.timing_us(),
                **_active_ticks(self.mpc)}


def _active_ticks(mpc) -> dict:
    """The summary's `active_ticks` where the MPC counts its active constraints."""
    return {"active_ticks": mpc.active_ticks()} if mpc.count_active else {}


class OffsetFreeStrategy(_DeviationMPC):
    """The MPC with a disturbance observer and (optionally) the periodic memory of d_hat."""

    kind = "offset_free_mpc"

    def __init__(self, model: IdentifiedModel, baseline_mm: float, dt: float, horizon: int = 15,
                 limits: Limits = Limits(), disturbance: str = "input",
                 observer_poles: Sequence[float] = (0.1, 0.15, 0.2), periodic_memory: bool = True,
                 memory_lag: int = 2, memory_gain: float = 0.5, solver: str = "daqp",
                 memory_on_change: str = "reshape", floor: Floor = Floor(),
                 trough_mm: float | None = None, guard_mm: float | None = None,
                 memory_index: str = "phase"):
        super().__init__(model, horizon, limits, solver, floor,
                         baseline_mm if trough_mm is None else trough_mm)
        A, B, C = model.A, model.B.ravel(), model.C.ravel()
        self.dm = DisturbanceModel.of(disturbance, B)
        self.detect_sv = detectability(A, C, self.dm)
        self.obs = Observer(A, B, C, self.dm, observer_poles)
        self.d_unit = "A" if disturbance == "input" else "mm"
        self.gain_mm_per_a = model.static_gain_mm_per_a
        self.bias = model.bias_at(baseline_mm)
        self.dt, self.periodic, self.memory_lag = dt, periodic_memory, memory_lag
        if memory_on_change not in ("reshape", "keep", "clear"):
            raise ValueError(f"memory_on_change must be reshape, keep or clear, "
                             f"got '{memory_on_change}'")
        self.on_change = memory_on_change
        self.guard_mm, self.guard_trips = guard_mm, 0
        # How a disturbance moves the predicted position: the convergence measure in mm.
        if disturbance == "input":
            effect = [C @ np.linalg.matrix_power(A, j) @ B for j in range(int(round(1.0 / dt)))]
        else:
            effect = [1.0]
        if memory_index not in ("phase", "ticks"):
            raise ValueError(f"memory_index must be phase or ticks, got '{memory_index}'")
        self.memory = DisturbanceMemory(int(round(3.0 / dt)), memory_gain, effect,
                                        resample=memory_index == "phase")
        self._d = np.zeros(horizon)

    def reset(self, baseline_mm: float) -> None:
        self.memory.clear()
        self.obs.z[:] = self.steady_state(baseline_mm)

    def command(self, pos, phase, r_now, ref):
        if self.guard_mm is not None and abs(pos - r_now) > self.guard_mm and self.memory.have_prev:
            # Divergence guard: the memory feeds its own error back beat after beat; far
            # off the reference, it is dropped and the MPC goes on without it.
            self.memory.clear(discard_current=True)
            self.guard_trips += 1
        r = self.preview(ref, phase)
        obs, mpc = self.obs, self.mpc
        remember = self.periodic and phase >= 0
        # An input disturbance goes straight into the QP's [x0; d] (`solve_xd`).
        d = mpc.xd_d if self.dm.kind == "input" else self._d
        if remember:
            self.memory.predict(phase, mpc.N, ref.period_ticks(), d, obs.d)
        else:
            d[:] = obs.d
        if d is self._d:
            du, status = mpc.solve(obs.x, r, d, None)
        else:
            mpc.xd_x[:] = obs.x
            du, status = mpc.solve_xd(r)
        obs.update(du, pos - self.y_op)
        if remember:
            self.memory.record(phase - self.memory_lag, obs.d)
        return du + self.u_op, status

    def steady_state(self, baseline_mm: float) -> np.ndarray:
        """[x; d] at rest at the baseline with the identified bias: both disturbance forms
        start from the same steady state of the model. The input form holds x at the
        baseline with d = bias; the output form has x where the same current puts the
        model, and d makes up the rest of the baseline (G0 bias)."""
        x = self.x0(baseline_mm)
        if self.dm.kind == "input":
            return np.append(x, self.bias)
        u = x[0] / self.gain_mm_per_a - self.bias  # the current that holds the baseline
        x = np.linalg.solve(np.eye(2) - self.obs.Aa[:2, :2], self.obs.Ba[:2] * u)
        return np.append(x, baseline_mm - self.y_op - x[0])

    @property
    def d_hat(self) -> float:
        return self.obs.d

    @property
    def convergence_mm(self) -> float:
        return self.memory.convergence

    def new_period(self, rr_s: float | None) -> float:
        return self.memory.new_period(rr_s) if self.periodic else float("nan")

    def new_shape(self, old: PulseShape, new: PulseShape) -> None:
        """Adapt the memory to the new pulse: delayed by the change of delay, its
        deviation from rest scaled by the ratio of the magnitudes ('reshape'); or
        cleared, or kept as it is (the paper: it is one beat out of date)."""
        super().new_shape(old, new)
        if self.on_change == "clear":
            self.memory.clear()
        elif self.on_change == "reshape":
            shift = int(round((new.delay_s - old.delay_s) / self.dt))
            # Scaled down only: scaled up, a small pulse's memory brings its noise along
            # (measured: deeper dips at the switch than with the old memory kept).
            scale = min(new.magnitude_mm / old.magnitude_mm, 1.0) if old.magnitude_mm > 0 else 1.0
            self.memory.reshape(shift, scale)

    def summary(self) -> dict:
        conv = self.memory.convergence
        return {"qp_failures": self.mpc.failures, "qp_timing_us": self.mpc.timing_us(),
                **_active_ticks(self.mpc), "disturbance_model": self.dm.kind,
                "periodic_memory": self.periodic, "detectability_sv": self.detect_sv,
                "guard_trips": self.guard_trips, "memory_resamples": self.memory.resamples,
                "last_convergence_mm": conv if np.isfinite(conv) else None}


# --------------------------------------------------------------------------- controller
def _of_ref(name: str) -> property:
    """An attribute of the reference stage, read and set through the controller."""
    return property(lambda self: getattr(self.ref, name), lambda self, v: setattr(self.ref, name, v))


class TrackingController(Controller):
    """Reference stage + strategy, stepped by the master (measurements: position, ECG)."""

    references = {"position": "reference_mm"}
    dt: float  # controller period [s]

    def __init__(self, strategy: Strategy, shape: PulseShape, dt: float, horizon: int = 15,
                 measurements: Sequence[str] = ("Motor.position", "Phantom.ecg"),
                 actuator: str = "Motor.current", timing: str = "seconds", rr_ref_s: float = 1.0):
        self.strategy, self.dt = strategy, dt
        self.ref = PulseReference(shape, dt, horizon, strategy.new_period, strategy.new_shape,
                                  timing, rr_ref_s)
        self.measurements = list(measurements)
        self.measurement_units = dict(zip(self.measurements, ("mm", "mV")))
        self.actuators = [actuator]
        self.log_channels = [("reference_mm", "mm"), ("trigger", "1"), ("pulse_phase", "1"),
                             ("d_hat", strategy.d_unit), ("d_convergence_mm", "mm"),
                             ("qp_status", "1")]
        self.reset(None)

    def reset(self, ctx) -> None:
        self.ref.reset()
        self.strategy.reset(self.ref.shape.baseline_mm)

    def step(self, t: float, y: np.ndarray, u: np.ndarray, log: np.ndarray) -> None:
        ref, strategy = self.ref, self.strategy
        pos, ecg = y.item(0), y.item(1)
        trig, phase = ref.update(t, ecg)
        r_now = ref.now(phase)
        u[0], log[5] = strategy.command(pos, phase, r_now, ref)
        log[0] = r_now
        log[1] = 1.0 if trig else 0.0
        log[2] = phase
        log[3] = strategy.d_hat
        conv = strategy.convergence_mm
        log[4] = conv if math.isfinite(conv) else -1.0

    def summary(self) -> dict:
        ref = self.ref
        return ({"kind": self.strategy.kind, "beats": ref.beats,
                 "triggers_ignored": ref.triggers_ignored, "horizon": ref.N,
                 "pulse_timing": ref.timing}
                | self.strategy.summary())


class LearnableTrackingController(TrackingController):
    """A tracking controller a learner can drive (icpwb.cosim.plugins.LearnableController):
    the pulse shape changes between beats, and each ended beat is reported with the
    strategy's memory convergence, which only a strategy with a disturbance memory
    brings below any epsilon."""

    # The learning loop reads and sets these between beats.
    shape, pending, on_period = _of_ref("shape"), _of_ref("pending"), _of_ref("on_period")

    def request_shape(self, shape: PulseShape) -> None:
        """Use this shape from the next pulse on (the current pulse is finished as it is)."""
        self.ref.pending = shape
