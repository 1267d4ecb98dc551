"""The tracking layer as one controller: QRS trigger -> pulse reference -> PID or MPC.

It honours cosim.controller_api: every tick it reads the measured motor position and
ECG, detects QRS complexes, runs the pulse reference (a new pulse starts on a
detection only once the previous pulse has ended; in between, the baseline), and asks
the inner controller for the current:
  * "pid": the PID baseline;
  * "mpc": the MPC with a plain state observer (no disturbance model);
  * "offset_free_mpc": the MPC with the disturbance observer, whose estimates of the
    last beat (indexed by ticks since the trigger) are fed into the next beat's
    predictions, d_hat(k+i-T).
A learning loop can change the pulse shape between beats (`request_shape`) and is told
about each completed beat through `on_period`.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .mpc import CondensedMPC, Limits
from .observer import DisturbanceMemory, DisturbanceModel, Observer, detectability
from .pid import PID, damped_integrator, simc_tuning
from .reference import PulseShape
from .sysid import IdentifiedModel
from .trigger import QRSDetector


@dataclass
class Period:
    """What the learning layer is told at each trigger about the beat that just ended."""

    index: int
    start_s: float
    end_s: float
    shape: PulseShape
    convergence_mm: float  # max |d'_k - d_k| over the beat (inf until two beats are stored)


class TrackingController:
    def __init__(self, kind: str, model: IdentifiedModel, shape: PulseShape,
                 horizon: int = 15, disturbance: str = "input",
                 observer_poles=(0.1, 0.15, 0.2), state_poles=(0.5, 0.55),
                 periodic_memory: bool = True, memory_lag: int = 2, memory_gain: float = 0.5,
                 pid_tau_c: float = 0.1,
                 limits: Limits = Limits(), measurements=("Motor.position", "Phantom.ecg"),
                 actuator: str = "Motor.current", dt: float = 0.01, solver: str = "daqp"):
        if kind not in ("pid", "mpc", "offset_free_mpc"):
            raise ValueError(f"unknown tracking controller '{kind}'")
        if abs(model.dt - dt) > 1e-12:
            raise ValueError(f"the identified model has dt={model.dt} s but the controller "
                             f"period is {dt} s")
        self.kind, self.model, self.dt = kind, model, dt
        self.shape = shape
        self.pending: PulseShape | None = None
        self.measurements = list(measurements)
        self.actuators = [actuator]
        self.log_channels = [("reference_mm", "mm"), ("trigger", "1"), ("pulse_phase", "1"),
                             ("d_hat", "A" if disturbance == "input" else "mm"),
                             ("d_convergence_mm", "mm"), ("qp_status", "1")]
        A, B, C = model.A, model.B.ravel(), model.C.ravel()
        self.N = horizon
        self.limits = limits
        self.disturbance = disturbance
        self.periodic = periodic_memory and kind == "offset_free_mpc"
        self.memory_lag = memory_lag
        self.detect_sv = None
        if kind == "pid":
            if model.a is not None and model.b is not None:
                a, b, k = model.a, model.b, model.k or 0.0
            else:
                (a, b), k = damped_integrator(A, B, dt), 0.0
            self.pid_gains = simc_tuning(a, b, dt, pid_tau_c, k)
            self.pid = PID(self.pid_gains, dt, limits.u)
        else:
            self.mpc = CondensedMPC(A, B, horizon, limits, solver=solver)
            if kind == "offset_free_mpc":
                self.dm = DisturbanceModel.of(disturbance, B)
                self.detect_sv = detectability(A, C, self.dm)
                self.obs = Observer(A, B, C, self.dm, observer_poles)
            else:  # plain state observer, with the nominal bias as a known input
                self.dm = DisturbanceModel.of("input", B)
                self.obs = _StateObserver(A, B, C, state_poles)
                self.obs.bias = model.bias_at(shape.baseline_mm)
        self.d_nominal = model.bias_at(shape.baseline_mm)
        # The convergence measure in mm: an input disturbance (A) through the model's
        # static gain C (I - A)^-1 B, so that epsilon = 0.01 mm means the same for both.
        self.mm_per_unit = 1.0
        if kind == "offset_free_mpc" and disturbance == "input":
            self.mm_per_unit = float(abs(C @ np.linalg.solve(np.eye(2) - A, B)))
        self.memory = DisturbanceMemory(capacity=int(round(3.0 / dt)), gain=memory_gain)
        self.on_period: Callable[[Period], None] | None = None
        self._r = np.zeros(horizon)
        self._d = np.zeros(horizon)
        self._steps = np.arange(1, horizon + 1)
        self.reset(None)

    # -- protocol ------------------------------------------------------------------
    def reset(self, ctx) -> None:
        self.qrs = QRSDetector(fs=1.0 / self.dt)
        self.k = -1
        self.k_trig: int | None = None
        self.beats = 0
        self.triggers_ignored = 0
        self.memory = DisturbanceMemory(capacity=self.memory.capacity, gain=self.memory.gain)
        if self.kind == "pid":
            self.pid.reset()
        else:
            self.obs.reset(np.array([self.shape.baseline_mm, 0.0]))
            if self.kind == "offset_free_mpc" and self.dm.kind == "input":
                self.obs.z[-1] = self.d_nominal  # start the estimate at the identified bias

    def step(self, t: float, y: np.ndarray, u: np.ndarray, log: np.ndarray) -> None:
        self.k += 1
        pos, ecg = float(y[0]), float(y[1])
        trig = self.qrs.update(ecg)
        if trig:
            self._trigger(t)
        phase = -1 if self.k_trig is None else self.k - self.k_trig
        r_now = self._reference(phase)
        status = 1
        if self.kind == "pid":
            cmd = self.pid.step(r_now, pos)
        else:
            self._preview(phase)
            x0 = self.obs.x
            if self.kind == "offset_free_mpc":
                d_now = self.obs.d
                if self.periodic and phase >= 0:
                    self.memory.predict(phase, self.N, self._period_ticks(), self._d, d_now)
                else:
                    self._d[:] = d_now
                if self.dm.kind == "output":
                    w_pos, w_vel = self._d, None
                else:
                    w_pos, w_vel = self.mpc.gam_p @ self._d, self.mpc.gam_v @ self._d
                cmd, status = self.mpc.solve(x0, self._r, w_pos, w_vel)
            else:  # no observer: the identified nominal input bias, fixed
                self._d[:] = self.d_nominal
                cmd, status = self.mpc.solve(x0, self._r, self.mpc.gam_p @ self._d,
                                             self.mpc.gam_v @ self._d)
            self.obs.update(cmd, pos)
            if self.kind == "offset_free_mpc" and phase >= 0:
                self.memory.record(phase - self.memory_lag, self.obs.d)
        u[0] = cmd
        log[0] = r_now
        log[1] = 1.0 if trig else 0.0
        log[2] = phase
        log[3] = self.obs.d if self.kind == "offset_free_mpc" else 0.0
        conv = self.memory.convergence * self.mm_per_unit
        log[4] = conv if np.isfinite(conv) else -1.0
        log[5] = status

    def summary(self) -> dict:
        out = {"kind": self.kind, "beats": self.beats, "triggers_ignored": self.triggers_ignored,
               "horizon": self.N}
        if self.kind != "pid":
            out["qp_failures"] = self.mpc.failures
        if self.kind == "offset_free_mpc":
            out |= {"disturbance_model": self.disturbance, "periodic_memory": self.periodic,
                    "detectability_sv": self.detect_sv,
                    "last_convergence_mm": (self.memory.convergence * self.mm_per_unit
                                            if np.isfinite(self.memory.convergence) else None)}
        return out

    # -- reference -----------------------------------------------------------------
    def request_shape(self, shape: PulseShape) -> None:
        """Use this shape from the next pulse on (the current pulse is finished as it is)."""
        self.pending = shape

    def _trigger(self, t: float) -> None:
        if self.k_trig is not None and (self.k - self.k_trig) * self.dt < self.shape.length_s:
            self.triggers_ignored += 1  # a pulse is still running: no new pulse
            return
        if self.k_trig is not None:
            conv = self.memory.new_period() * self.mm_per_unit if self.periodic else float("nan")
            if self.on_period is not None:
                self.on_period(Period(self.beats, self.k_trig * self.dt, t, self.shape, conv))
        if self.pending is not None:
            self.shape, self.pending = self.pending, None
        self.k_trig = self.k
        self.beats += 1

    def _period_ticks(self) -> int | None:
        rr = self.qrs.rr_s
        return None if rr is None else int(round(rr / self.dt))

    def _reference(self, phase: int) -> float:
        return self.shape.baseline_mm if phase < 0 else self.shape.position(phase * self.dt)

    def _preview(self, phase: int) -> None:
        """r_{k+1..k+N}: the current pulse, then the next one expected after one RR interval."""
        if phase < 0:
            self._r[:] = self.shape.baseline_mm
            return
        ahead = (phase + self._steps) * self.dt
        rr = self.qrs.rr_s
        if rr is not None and rr > self.shape.length_s:
            ahead = np.where(ahead >= rr, ahead - rr, ahead)
        self._r[:] = self.shape.position(ahead)


class _StateObserver:
    """Luenberger observer of x alone (for the MPC without disturbance model)."""

    def __init__(self, A, B, C, poles):
        from scipy.signal import place_poles

        self.A, self.B, self.C = np.asarray(A), np.asarray(B).ravel(), np.asarray(C).ravel()
        self.L = place_poles(self.A.T, self.C.reshape(-1, 1), np.asarray(poles)).gain_matrix.T.ravel()
        self.z = np.zeros(2)
        self.bias = 0.0

    def reset(self, x0) -> None:
        self.z = np.array(x0, float)

    def update(self, u: float, y: float) -> None:
        self.z = self.A @ self.z + self.B * (u + self.bias) + self.L * (y - self.C @ self.z)

    @property
    def x(self) -> np.ndarray:
        return self.z

    @property
    def d(self) -> float:
        return self.bias


def from_scenario(loaded) -> TrackingController:
    """Build the tracking controller a scenario describes (model file relative to it)."""
    sc = loaded.scenario
    spec = sc.controller
    if not spec.model:
        raise ValueError(f"{loaded.source}: controller.model: the {spec.type} controller needs "
                         f"an identified model file (make one with `icpwb identify`)")
    path = Path(spec.model)
    path = path if path.is_absolute() else loaded.base_dir / path
    model = IdentifiedModel.load(path)
    shape = (sc.reference.shape() if sc.reference else PulseShape())
    lim = sc.plant.limits
    limits = Limits(pos=(lim["position"].min, lim["position"].max),
                    vel=(lim["velocity"].min, lim["velocity"].max),
                    u=(lim["current"].min, lim["current"].max))
    opts = dict(spec.options)
    return TrackingController(spec.type, model, shape, limits=limits,
                              measurements=tuple(spec.measurements), actuator=spec.actuator,
                              dt=spec.period, **opts)
