"""icpwb.control.plugin and icpwb.control.tracking: option validation, building from roles and
limits, the reference stage and the three strategies (no FMUs: the identified model is
the plant here)."""
from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from icpwb.control.model import IdentifiedModel
from icpwb.control.mpc import Limits
from icpwb.control.plugin import MPCPlugin, OffsetFreeMPCPlugin, PIDPlugin, ReferenceSpec
from icpwb.control.reference import PulseShape
from icpwb.control.tracking import (Floor, MPCStrategy, OffsetFreeStrategy, PIDStrategy,
                              PulseReference, TrackingController)
from icpwb.cosim import plugins
from icpwb.cosim.plugins import Controller, ControllerIO, LimitView, PluginError, Roles, RunContext
from icpwb.cosim.config.scenario import SCENARIO_DIR

MODEL_FILE = SCENARIO_DIR / "motor_model.json"
MODEL = IdentifiedModel.load(MODEL_FILE)
MODEL_JSON = json.loads(MODEL_FILE.read_text())
DT = 0.01
ROLES = {"position": "Drive.position", "velocity": "Drive.velocity", "current": "Drive.current",
         "ecg": "Brain.ecg", "icp": "Brain.icp"}
LIMITS = {"position": LimitView("Drive.position", 0.0, 2.6),
          "velocity": LimitView("Drive.velocity", -100.0, 100.0),
          "current": LimitView("Drive.current", -10.0, 10.0)}
KINDS = [(PIDPlugin, "pid"), (MPCPlugin, "mpc"), (OffsetFreeMPCPlugin, "offset_free_mpc")]


def _ctx(tmp_path, roles=ROLES, limits=LIMITS, period=DT) -> RunContext:
    shutil.copy(MODEL_FILE, tmp_path / "model.json")
    return RunContext(period=period, seed=1, base_dir=tmp_path, roles=Roles(roles), limits=limits)


def _build(plugin, tmp_path, io=ControllerIO(None, None), reference=None, **kw):
    options = plugin.options_model.model_validate({"model": "model.json"})
    return plugin.build(options, reference, io, _ctx(tmp_path, **kw))


# --------------------------------------------------------------------------- options
def test_entry_points_give_the_three_plugins():
    for cls, kind in KINDS:
        assert isinstance(plugins.load(plugins.CONTROLLERS, kind), cls)
    assert [plugins.supports_learning(cls) for cls, _ in KINDS] == [False, False, True]


@pytest.mark.parametrize("cls, kind", KINDS)
def test_a_missing_model_is_refused_naming_the_kind(cls, kind):
    for data in ({}, {"model": ""}):
        with pytest.raises(ValidationError) as err:
            cls.options_model.model_validate(data)
        first = err.value.errors()[0]
        assert first["loc"] == ("model",)
        assert first["msg"] == (f"Value error, the {kind} controller needs an identified model "
                                f"file (make one with `icpwb identify`)")


def test_options_defaults_are_todays():
    o = OffsetFreeMPCPlugin.options_model.model_validate({"model": "m.json"})
    assert o.model_dump() == {
        "model": "m.json", "horizon": 15, "disturbance": "input",
        "observer_poles": (0.1, 0.15, 0.2), "state_poles": (0.5, 0.55), "periodic_memory": True,
        "memory_lag": 2, "memory_gain": 0.5, "memory_on_change": "reshape", "memory_index": "phase",
        "undershoot_mm": 0.0, "brake_lead_s": 0.006, "guard_mm": None, "velocity_backoff": 1.0, "count_active": False,
        "pid_tau_c": 0.1,
        "solver": "daqp"}
    with pytest.raises(ValidationError):
        o.horizon = 20  # frozen


@pytest.mark.parametrize("bad", [
    {"horizn": 15}, {"horizon": 0}, {"horizon": 201}, {"horizon": True}, {"horizon": 2.5},
    {"disturbance": "state"}, {"observer_poles": [0.1, 0.1, 0.2]}, {"observer_poles": [0.1, 0.2]},
    {"state_poles": [0.5, 1.0]}, {"state_poles": [-1.0, 0.5]}, {"periodic_memory": "yes"},
    {"memory_lag": -1}, {"memory_gain": 0.0}, {"memory_gain": 1.5}, {"pid_tau_c": math.inf},
    {"pid_tau_c": 0.0}, {"solver": "gurobi"}, {"memory_on_change": "reset"},
    {"undershoot_mm": -0.1}, {"brake_lead_s": 1.0}, {"guard_mm": 0.0},
    {"velocity_backoff": 0.0}, {"velocity_backoff": 1.5}, {"count_active": 1}])
def test_bad_options_are_refused_at_their_key(bad):
    with pytest.raises(ValidationError) as err:
        MPCPlugin.options_model.model_validate({"model": "m.json"} | bad)
    assert err.value.errors()[0]["loc"][0] == next(iter(bad))


def test_reference_section_defaults_and_bounds():
    assert ReferenceSpec().shape() == PulseShape()
    r = ReferenceSpec(magnitude_mm=0.5, delay_s=0.1)
    assert r.shape().peak_mm == pytest.approx(1.13) and r.shape().length_s == pytest.approx(0.31)
    for bad in ({"rise_s": 0.0}, {"magnitude_mm": -0.1}, {"delay_s": 1.5}, {"baseline": 0.6},
                {"baseline_mm": True}, {"baseline_mm": math.nan}):
        with pytest.raises(ValidationError):
            ReferenceSpec.model_validate(bad)


def test_check_refuses_a_pulse_outside_the_position_limit(tmp_path):
    plugin = OffsetFreeMPCPlugin()
    tight = _ctx(tmp_path, limits={"position": LimitView("Drive.position", 0.5, 1.5)})
    with pytest.raises(ValueError) as err:
        plugin.check(None, ReferenceSpec(), tight)
    assert str(err.value) == ("reference.magnitude_mm: baseline 0.63 + magnitude 1.0 = 1.63 mm "
                              "breaks the position limit 1.5 mm")
    with pytest.raises(ValueError) as err:
        plugin.check(None, ReferenceSpec(magnitude_mm=0.5, neg_magnitude_mm=0.2), tight)
    assert str(err.value) == ("reference.neg_magnitude_mm: baseline 0.63 - 0.2 is below the "
                              "position limit 0.5 mm")
    plugin.check(None, ReferenceSpec(magnitude_mm=0.87), tight)  # 1.5 mm exactly: allowed
    plugin.check(None, ReferenceSpec(magnitude_mm=5.0), _ctx(tmp_path, limits={}))  # no limit
    plugin.check(None, None, tight)  # no reference section: the default pulse, unchecked


def _input_form_sv(model: IdentifiedModel) -> float:
    """Smallest singular value of [[I - A, -B], [C, 0]] (the input disturbance form:
    B_d = B, C_d = 0), by scipy."""
    from scipy.linalg import svdvals

    A, B, C = model.A, model.B.reshape(2, 1), model.C.reshape(1, 2)
    return float(svdvals(np.block([[np.eye(2) - A, -B], [C, np.zeros((1, 1))]]))[-1])


def _mpc_steady_offset(model: IdentifiedModel, bias_assumed: float, bias_true: float, r: float,
                       poles=(0.5, 0.55), N: int = 15, eps: float = 1e-6) -> float:
    """Steady-state position error of the plain MPC, solved as one linear system: the
    plant x = A x + B (u + d), the predicting observer z = A z + B (u + b) + L C (x - z)
    (L placed by scipy.signal.place_poles), and the unconstrained MPC's first move
    u = g (r - Phi z - Gamma b) with g the first row of (G'G + eps I)^-1 G' for
    sum_i (y_i - r)^2 + eps sum_i u_i^2 over N steps (icpwb.control.mpc's cost)."""
    from scipy.signal import place_poles

    A, B, C = model.A, model.B.ravel(), model.C.ravel()
    L = place_poles(A.T, C[:, None], list(poles)).gain_matrix.ravel()
    Phi = np.array([C @ np.linalg.matrix_power(A, i + 1) for i in range(N)])
    G = np.array([[C @ np.linalg.matrix_power(A, i - j) @ B if j <= i else 0.0 for j in range(N)]
                  for i in range(N)])
    g = np.linalg.solve(G.T @ G + eps * np.eye(N), G.T)[0]
    S, rhs = np.zeros((5, 5)), np.zeros(5)  # unknowns x (2), z (2), u
    S[0:2, 0:2], S[0:2, 4], rhs[0:2] = np.eye(2) - A, -B, B * bias_true
    S[2:4, 2:4], S[2:4, 0:2] = np.eye(2) - A + np.outer(L, C), -np.outer(L, C)
    S[2:4, 4], rhs[2:4] = -B, B * bias_assumed
    S[4, 2:4], S[4, 4], rhs[4] = g @ Phi, 1.0, g @ (np.full(N, r) - G @ np.full(N, bias_assumed))
    x = np.linalg.solve(S, rhs)
    return float(C @ x[:2] - r)


# ----------------------------------------------------------------------------- build
def test_build_takes_channels_from_the_roles(tmp_path):
    c = _build(OffsetFreeMPCPlugin(), tmp_path, reference=ReferenceSpec(magnitude_mm=0.5))
    assert isinstance(c, Controller) and isinstance(c.strategy, OffsetFreeStrategy)
    assert c.measurements == ["Drive.position", "Brain.ecg"] and c.actuators == ["Drive.current"]
    assert c.measurement_units == {"Drive.position": "mm", "Brain.ecg": "mV"}
    assert c.references == {"position": "reference_mm"}
    assert c.log_channels == [("reference_mm", "mm"), ("trigger", "1"), ("pulse_phase", "1"),
                              ("d_hat", "A"), ("d_convergence_mm", "mm"), ("qp_status", "1")]
    assert c.dt == DT and c.shape.magnitude_mm == 0.5
    assert c.summary() == {"kind": "offset_free_mpc", "beats": 0, "triggers_ignored": 0,
                           "horizon": 15, "pulse_timing": "seconds", "qp_failures": 0,
                           "qp_timing_us": {},
                           "disturbance_model": "input", "memory_resamples": 0,
                           "periodic_memory": True,
                           "detectability_sv": pytest.approx(_input_form_sv(MODEL), rel=1e-12),
                           "guard_trips": 0, "last_convergence_mm": None}
    explicit = _build(PIDPlugin(), tmp_path, ControllerIO(["M.pos", "P.ecg"], "M.i"))
    assert explicit.measurements == ["M.pos", "P.ecg"] and explicit.actuators == ["M.i"]
    assert explicit.summary() == {"kind": "pid", "beats": 0, "triggers_ignored": 0, "horizon": 15,
                                  "pulse_timing": "seconds"}


def test_build_limits_unbounded_where_the_scenario_sets_none(tmp_path):
    limits = {"position": LimitView("Drive.position", 0.0, 2.6),
              "current": LimitView("Drive.current", -5.0, None)}
    mpc = _build(MPCPlugin(), tmp_path, limits=limits).strategy
    assert mpc.limits == Limits(pos=(0.0, 2.6), vel=(-math.inf, math.inf), u=(-5.0, math.inf))
    # The QP's lower position bound is the floor: the pulse's trough (undershoot 0 mm).
    assert mpc.mpc.limits == Limits(pos=(0.63, 2.6), vel=(-math.inf, math.inf), u=(-5.0, math.inf))
    pid = _build(PIDPlugin(), tmp_path, limits=limits).strategy.pid
    assert (pid.lo, pid.hi) == (-5.0, math.inf)
    full = _build(MPCPlugin(), tmp_path).strategy
    assert full.limits == Limits()  # the default limits are today's MPC box


def test_build_errors_are_one_line(tmp_path):
    no_ecg = {k: v for k, v in ROLES.items() if k != "ecg"}
    with pytest.raises(PluginError, match="the mpc controller needs the role 'ecg'"):
        _build(MPCPlugin(), tmp_path, roles=no_ecg)
    with pytest.raises(ValueError, match=r"reads \[position, ecg\], got \['A.x'\]"):
        _build(MPCPlugin(), tmp_path, ControllerIO(["A.x"], None))
    with pytest.raises(ValueError) as err:
        _build(PIDPlugin(), tmp_path, period=0.02)
    assert str(err.value) == ("the identified model has dt=0.01 s but the controller period "
                              "is 0.02 s")
    options = PIDPlugin.options_model.model_validate({"model": "missing.json"})
    with pytest.raises(ValueError, match="missing.json: cannot read the identified model") as err:
        PIDPlugin().build(options, None, ControllerIO(None, None), _ctx(tmp_path))
    assert "\n" not in str(err.value)


def test_control_imports_no_scipy_optimize():
    """The estimator (scipy.optimize) stays in icpwb.control.identify; scipy.signal (which loads
    scipy.optimize too) only comes in when a detector or an observer is built."""
    code = ("import sys, icpwb.control.plugin, icpwb.control.tracking, icpwb.control.model; print(sorted("
            "m for m in sys.modules if m.startswith(('scipy.optimize', 'scipy.signal'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------------------- reference stage
class _Beats:
    """A QRS detector stand-in: detections at given ticks and a fixed RR estimate."""

    def __init__(self, ticks, rr_s=None):
        self.ticks, self.rr_s, self.k = set(ticks), rr_s, -1

    def update(self, ecg: float) -> bool:
        self.k += 1
        return self.k in self.ticks


def test_reference_stage_starts_pulses_and_reports_beats():
    ref = PulseReference(PulseShape(), DT, 15, new_period=lambda rr: 0.25)
    ref.qrs = _Beats([10, 20, 110, 210])
    periods = []
    ref.on_period = periods.append
    second = PulseShape(magnitude_mm=0.4)
    out = {}
    for k in range(220):
        if k == 50:
            ref.pending = second
        out[k] = ref.update(k * DT, 0.0)
    assert out[9] == (False, -1) and out[10] == (True, 0) and out[30] == (False, 20)
    assert out[20] == (True, 10)  # the pulse (0.27 s) still runs: this trigger is ignored
    assert out[110] == (True, 0) and ref.triggers_ignored == 1 and ref.beats == 3
    assert [(p.index, p.start_s, p.end_s, p.convergence_mm) for p in periods] == [
        (1, 0.1, 1.1, 0.25), (2, 1.1, 2.1, 0.25)]
    assert periods[0].shape == PulseShape() and periods[1].shape is second  # pending from 110 on
    assert ref.now(-1) == 0.63 and ref.now(9) == pytest.approx(0.63 + 0.2)  # mid-rise of 0.4 mm


def test_preview_wraps_into_the_next_expected_pulse():
    ref = PulseReference(PulseShape(), DT, 15)
    assert np.array_equal(ref.preview(-1), np.full(15, 0.63))
    ref.qrs = _Beats([], rr_s=0.5)
    r = ref.preview(45)  # 0.46..0.60 s since the trigger; from 0.50 s on the next pulse
    assert np.allclose(r[:4], 0.63) and r[4] == 0.63  # after the pulse, then its delay
    assert r[-1] == pytest.approx(0.63 + 1.0 * (0.10 - 0.06) / 0.06)  # 0.10 s into the next
    assert ref.period_ticks() == 50


# ------------------------------------------------------------------------ strategies
def _closed_loop(strategy, d_true: float, n: int = 300):
    """The identified model as the plant, with a constant input bias d_true [A]; the ECG
    is flat, so the reference is the baseline, 1.0 mm."""
    c = TrackingController(strategy, PulseShape(baseline_mm=1.0), DT)
    x, u, log = np.array([0.8, 0.0]), np.zeros(1), np.zeros(6)
    for k in range(n):
        c.step(k * DT, np.array([x[0], 0.0]), u, log)
        x = MODEL.A @ x + MODEL.B.ravel() * (u[0] + d_true)
    return x[0], log


def test_strategies_against_an_unknown_bias():
    nominal = MODEL.bias_at(1.0)
    sb = MODEL.candidates["spring"]["segment_bias_a"]  # the fit's bias line over position
    assert nominal == pytest.approx(sb["at_0mm"] + sb["per_mm"] * 1.0, rel=1e-15)
    wrong = nominal + 0.3  # what the identification did not see
    # The PID integrates the error away, whatever the bias.
    pos, log = _closed_loop(PIDStrategy(MODEL, DT), wrong)
    assert pos == pytest.approx(1.0, abs=1e-9) and list(log) == [1.0, 0.0, -1.0, 0.0, -1.0, 1.0]
    # The plain MPC assumes the nominal bias: exact with it, a lasting offset without it.
    assert _closed_loop(MPCStrategy(MODEL, 1.0), nominal)[0] == pytest.approx(1.0, abs=1e-6)
    pos, log = _closed_loop(MPCStrategy(MODEL, 1.0), wrong)
    assert pos - 1.0 == pytest.approx(_mpc_steady_offset(MODEL, nominal, wrong, 1.0), abs=1e-6)
    assert pos - 1.0 == pytest.approx(0.3466, abs=1e-4)  # the derived value, rounded
    assert log[3] == 0.0 and log[5] == 1.0
    # The offset-free MPC estimates the bias (d_hat, logged) and removes the offset.
    of = OffsetFreeStrategy(MODEL, 1.0, DT)
    pos, log = _closed_loop(of, wrong)
    assert pos == pytest.approx(1.0, abs=1e-6) and log[3] == pytest.approx(wrong, abs=1e-6)
    gain = float(np.ravel(MODEL.C @ np.linalg.solve(np.eye(2) - MODEL.A, MODEL.B))[0])
    # mm per A: the spring model x'' = -a x' - k x + b u at rest, x = b/k u (the ZOH
    # discretisation keeps the static gain)
    assert gain == pytest.approx(MODEL_JSON["b"] / MODEL_JSON["k"], rel=1e-12)
    assert MODEL.static_gain_mm_per_a == pytest.approx(gain, rel=1e-12)
    assert log[4] == -1.0 and math.isinf(of.convergence_mm)  # no beat: no memory yet


def _deviation_twin(model: IdentifiedModel, position_mm: float) -> IdentifiedModel:
    """The same (A, B) as a deviation model about `position_mm` and the current that holds
    it there with the nominal bias: the same plant, in other coordinates."""
    hold = position_mm / model.static_gain_mm_per_a - model.bias_at(position_mm)
    return IdentifiedModel(A=model.A, B=model.B, C=model.C, dt=model.dt, fit_pct=0.0,
                           validation_fit_pct=0.0, validation_nrmse_pct=0.0,
                           validation_max_error_mm=0.0, structure=model.structure,
                           op_position_mm=position_mm, op_current_a=hold)


def test_the_mpc_in_deviation_variables_is_the_same_controller():
    """About an operating point the MPC shifts position, reference, limits and current;
    for the same plant it does what the absolute model's MPC does (up to the 1e-6 u^2 that
    keeps the QP strictly convex: it now weighs the deviation from the holding current)."""
    twin = _deviation_twin(MODEL, 1.0)
    assert twin.deviation and twin.bias_at(1.0) == 0.0 and not MODEL.deviation
    for kind in (MPCStrategy, OffsetFreeStrategy):
        args = (DT,) if kind is OffsetFreeStrategy else ()
        absolute, deviation = kind(MODEL, 1.0, *args), kind(twin, 1.0, *args)
        assert deviation.mpc.limits.u == pytest.approx((-10.0 - twin.op_current_a,
                                                        10.0 - twin.op_current_a))
        assert deviation.mpc.limits.pos == pytest.approx((-1.0, 1.6))
        u_abs = _closed_loop(absolute, MODEL.bias_at(1.0), 100)
        u_dev = _closed_loop(deviation, MODEL.bias_at(1.0), 100)
        assert u_dev[0] == pytest.approx(u_abs[0], abs=1e-5) and u_dev[0] == pytest.approx(1.0)


def test_both_disturbance_forms_start_from_the_same_steady_state():
    """At rest at the baseline, both observers predict the measured baseline and imply the
    same holding current: the input form through d = bias, the output form through the
    position offset that bias causes."""
    forms = {kind: OffsetFreeStrategy(MODEL, 0.63, DT, disturbance=kind) for kind in ("input", "output")}
    holds = {}
    for kind, of in forms.items():
        z = of.steady_state(0.63)
        assert of.obs.Ca @ z == pytest.approx(0.63, abs=1e-12)  # predicts the baseline
        Aa, Ba = of.obs.Aa, of.obs.Ba
        # The current that keeps z where it is: z = Aa z + Ba u.
        holds[kind] = float(np.linalg.lstsq(Ba[:, None], z - Aa @ z, rcond=None)[0][0])
    assert holds["input"] == pytest.approx(holds["output"], abs=1e-9)
    assert forms["output"].steady_state(0.63)[2] == pytest.approx(
        MODEL.static_gain_mm_per_a * MODEL.bias_at(0.63), rel=1e-9)


def test_offset_free_memory_only_when_periodic():
    of = OffsetFreeStrategy(MODEL, 0.63, DT, periodic_memory=False, disturbance="output",
                            observer_poles=(0.3, 0.35, 0.4))
    assert math.isnan(of.new_period(None)) and of.d_unit == "mm"
    periodic = OffsetFreeStrategy(MODEL, 0.63, DT)
    for phase in range(50):
        periodic.memory.record(phase, 0.1)
    assert math.isinf(periodic.new_period(None))  # the first beat: nothing to compare with
    for phase in range(50):
        periodic.memory.record(phase, 0.3)
    # The change of 0.2 A in mm of position: through the model's response to it, which
    # after 50 ticks has reached the static gain.
    assert periodic.new_period(None) == pytest.approx(0.2 * MODEL.static_gain_mm_per_a, rel=1e-6)
    assert periodic.summary()["last_convergence_mm"] == pytest.approx(
        0.2 * MODEL_JSON["b"] / MODEL_JSON["k"], rel=1e-6)


@pytest.mark.parametrize("gain", [0.25, 0.5, 1.0])
def test_the_convergence_measure_does_not_depend_on_the_memory_gain(gain):
    """max |d'_k - d_k| compares this beat's estimates with the memory used during it,
    before the memory moves: the same estimates give the same measure whatever the gain."""
    of = OffsetFreeStrategy(MODEL, 0.63, DT, memory_gain=gain, disturbance="output",
                            observer_poles=(0.3, 0.35, 0.4))
    rng = np.random.default_rng(4)
    beats = [0.05 + 0.01 * rng.standard_normal(80) for _ in range(2)]
    for beat in beats:
        for phase, d in enumerate(beat):
            of.memory.record(phase, d)
        measure = of.new_period(None)
    assert measure == pytest.approx(np.max(np.abs(beats[1] - beats[0])), rel=1e-12)
    assert of.memory.prev[:80] == pytest.approx(beats[0] + gain * (beats[1] - beats[0]))


def _pulse_memory(of: OffsetFreeStrategy, shape: PulseShape, rest: float = 0.02) -> np.ndarray:
    """Two beats of a disturbance that follows the pulse (A per mm), rest level `rest`."""
    t = np.arange(100) * DT
    d = rest + 0.2 * (shape.position(t) - shape.baseline_mm)
    for _ in range(2):
        for phase, v in enumerate(d):
            of.memory.record(phase, v)
        of.new_period(None)
    return d


def test_a_new_pulse_reshapes_the_memory():
    """At a change of theta the memory is delayed by the change of delay and its deviation
    from the rest level scaled by the ratio of the magnitudes (down only); at rest it is
    flat. 'keep' leaves it, 'clear' drops it."""
    old = PulseShape(delay_s=0.06, magnitude_mm=1.0)
    of = OffsetFreeStrategy(MODEL, 0.63, DT, memory_gain=1.0)
    d = _pulse_memory(of, old)
    of.new_shape(old, replace(old, delay_s=0.1, magnitude_mm=0.5))
    assert of.memory.prev[:100] == pytest.approx(np.r_[np.full(4, 0.02), 0.02 + 0.5 * (d[:96] - 0.02)])
    of.new_shape(replace(old, delay_s=0.1, magnitude_mm=0.5), replace(old, magnitude_mm=0.0))
    assert np.allclose(of.memory.prev[:100], 0.02)  # the rest phase: no pulse remembered
    up = OffsetFreeStrategy(MODEL, 0.63, DT, memory_gain=1.0)
    d = _pulse_memory(up, old)
    up.new_shape(old, replace(old, magnitude_mm=1.2))  # up: kept, not amplified
    assert up.memory.prev[:100] == pytest.approx(d)
    for mode, have in (("keep", True), ("clear", False)):
        other = OffsetFreeStrategy(MODEL, 0.63, DT, memory_gain=1.0, memory_on_change=mode)
        d = _pulse_memory(other, old)
        other.new_shape(old, replace(old, magnitude_mm=0.0))
        assert other.memory.have_prev is have
        if have:
            assert other.memory.prev[:100] == pytest.approx(d)


def test_the_reference_stage_tells_the_strategy_of_a_new_shape():
    seen = []
    ref = PulseReference(PulseShape(), DT, 15, new_shape=lambda old, new: seen.append((old, new)))
    ref.qrs = _Beats([10, 110, 210])
    second = PulseShape(magnitude_mm=0.4)
    for k in range(220):
        if k in (50, 150):
            ref.pending = second  # the second time the same shape: no change to tell
        ref.update(k * DT, 0.0)
    assert seen == [(PulseShape(), second)]


def test_the_floor_holds_the_plan_above_the_trough_with_a_braking_lead():
    """The QP's lower position bound is the pulse's trough less the undershoot, applied to
    y + lead v; a new pulse with a negative magnitude moves it down."""
    of = OffsetFreeStrategy(MODEL, 0.63, DT, floor=Floor(0.01, 0.006))
    assert of.mpc.limits.pos == pytest.approx((0.62, 2.6)) and of.mpc.lead == 0.006
    _, _, A, bl, _ = of.mpc.qp(np.array([0.7, -20.0]), np.full(15, 0.63))
    N, g = 15, 45
    assert np.allclose(A[N:2 * N, :N], of.mpc.gam_p + 0.006 * of.mpc.gam_v)  # after the box
    off = of.mpc.phi_p @ [0.7, -20.0] + 0.006 * (of.mpc.phi_v @ [0.7, -20.0])
    assert np.allclose(bl[g + N:g + 2 * N], 0.62 - off)
    of.new_shape(PulseShape(), PulseShape(neg_magnitude_mm=0.1))
    assert of.mpc.limits.pos == pytest.approx((0.52, 2.6))
    assert OffsetFreeStrategy(MODEL, 0.63, DT).mpc.limits.pos == (0.0, 2.6)  # no floor


def test_the_divergence_guard_drops_the_memory_and_counts():
    of = OffsetFreeStrategy(MODEL, 0.63, DT, guard_mm=0.2)
    c = TrackingController(of, PulseShape(), DT)
    _pulse_memory(of, PulseShape())
    u, log = np.zeros(1), np.zeros(6)
    c.step(0.0, np.array([0.7, 0.0]), u, log)  # 0.07 mm off: nothing
    assert of.memory.have_prev and of.guard_trips == 0
    c.step(0.01, np.array([0.9, 0.0]), u, log)  # 0.27 mm off: dropped, this beat's record too
    assert not of.memory.have_prev and of.guard_trips == 1
    of.memory.record(5, 1.0)
    assert math.isinf(of.new_period(None)) and not of.memory.have_prev
    assert of.summary()["guard_trips"] == 1


def test_the_learnable_controller_is_the_offset_free_one(tmp_path):
    from icpwb.cosim.plugins import LearnableController, missing_members

    built = {kind: _build(cls(), tmp_path) for cls, kind in KINDS}
    assert [isinstance(c, LearnableController) for c in built.values()] == [False, False, True]
    assert missing_members(built["pid"], LearnableController) == [
        "shape", "pending", "on_period", "request_shape"]
    c = built["offset_free_mpc"]
    new = PulseShape(delay_s=0.1)
    c.request_shape(new)
    assert c.pending is new and c.ref.pending is new  # taken over at the next trigger


def test_tracking_plugins_print_the_qp_time_beside_the_tick():
    s = {"controller": {"qp_timing_us": {"p50": 20.0, "p99": 31.25, "n": 9}},
         "controller_timing_us": {"p50": 37.0, "p99": 50.0, "max": 60.0, "n": 9}}
    assert MPCPlugin().summary_lines(s) == [
        "QP solve: p50 20.0 us, p99 31.2 us (the tick takes 1.85x its QP)"]  # 37 / 20
    assert PIDPlugin().summary_lines({"controller": {"kind": "pid"}}) == []
