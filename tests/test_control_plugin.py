"""control.plugin and control.tracking: option validation, building from roles and
limits, the reference stage and the three strategies (no FMUs: the identified model is
the plant here)."""
from __future__ import annotations

import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from control.model import IdentifiedModel
from control.mpc import Limits
from control.plugin import MPCPlugin, OffsetFreeMPCPlugin, PIDPlugin, ReferenceSpec
from control.reference import PulseShape
from control.tracking import (MPCStrategy, OffsetFreeStrategy, PIDStrategy, PulseReference,
                              TrackingController)
from cosim import plugins
from cosim.plugins import Controller, ControllerIO, LimitView, PluginError, Roles, RunContext
from cosim.scenario import SCENARIO_DIR

MODEL_FILE = SCENARIO_DIR / "motor_model.json"
MODEL = IdentifiedModel.load(MODEL_FILE)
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
    assert [cls.supports_learning for cls, _ in KINDS] == [False, False, True]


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
        "memory_lag": 2, "memory_gain": 0.5, "pid_tau_c": 0.1, "solver": "daqp"}
    with pytest.raises(ValidationError):
        o.horizon = 20  # frozen


@pytest.mark.parametrize("bad", [
    {"horizn": 15}, {"horizon": 0}, {"horizon": 201}, {"horizon": True}, {"horizon": 2.5},
    {"disturbance": "state"}, {"observer_poles": [0.1, 0.1, 0.2]}, {"observer_poles": [0.1, 0.2]},
    {"state_poles": [0.5, 1.0]}, {"state_poles": [-1.0, 0.5]}, {"periodic_memory": "yes"},
    {"memory_lag": -1}, {"memory_gain": 0.0}, {"memory_gain": 1.5}, {"pid_tau_c": math.inf},
    {"pid_tau_c": 0.0}, {"solver": "gurobi"}])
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
                           "horizon": 15, "qp_failures": 0, "disturbance_model": "input",
                           "periodic_memory": True,
                           "detectability_sv": pytest.approx(0.011478611837420032, rel=1e-12),
                           "last_convergence_mm": None}
    explicit = _build(PIDPlugin(), tmp_path, ControllerIO(["M.pos", "P.ecg"], "M.i"))
    assert explicit.measurements == ["M.pos", "P.ecg"] and explicit.actuators == ["M.i"]
    assert explicit.summary() == {"kind": "pid", "beats": 0, "triggers_ignored": 0, "horizon": 15}


def test_build_limits_unbounded_where_the_scenario_sets_none(tmp_path):
    limits = {"position": LimitView("Drive.position", 0.0, 2.6),
              "current": LimitView("Drive.current", -5.0, None)}
    mpc = _build(MPCPlugin(), tmp_path, limits=limits).strategy.mpc
    assert mpc.limits == Limits(pos=(0.0, 2.6), vel=(-math.inf, math.inf), u=(-5.0, math.inf))
    pid = _build(PIDPlugin(), tmp_path, limits=limits).strategy.pid
    assert (pid.lo, pid.hi) == (-5.0, math.inf)
    full = _build(MPCPlugin(), tmp_path).strategy.mpc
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
    """The estimator (scipy.optimize) stays in control.identify; scipy.signal (which loads
    scipy.optimize too) only comes in when a detector or an observer is built."""
    code = ("import sys, control.plugin, control.tracking, control.model; print(sorted("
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
    ref = PulseReference(PulseShape(), DT, 15, new_period=lambda: 0.25)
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
    assert nominal == pytest.approx(0.4896, abs=1e-4)
    wrong = nominal + 0.3  # what the identification did not see
    # The PID integrates the error away, whatever the bias.
    pos, log = _closed_loop(PIDStrategy(MODEL, DT), wrong)
    assert pos == pytest.approx(1.0, abs=1e-9) and list(log) == [1.0, 0.0, -1.0, 0.0, -1.0, 1.0]
    # The plain MPC assumes the nominal bias: exact with it, a lasting offset without it.
    assert _closed_loop(MPCStrategy(MODEL, 1.0), nominal)[0] == pytest.approx(1.0, abs=1e-6)
    pos, log = _closed_loop(MPCStrategy(MODEL, 1.0), wrong)
    assert pos - 1.0 == pytest.approx(0.3466, abs=1e-3)
    assert log[3] == 0.0 and log[5] == 1.0
    # The offset-free MPC estimates the bias (d_hat, logged) and removes the offset.
    of = OffsetFreeStrategy(MODEL, 1.0, DT)
    pos, log = _closed_loop(of, wrong)
    assert pos == pytest.approx(1.0, abs=1e-6) and log[3] == pytest.approx(wrong, abs=1e-6)
    gain = float(np.ravel(MODEL.C @ np.linalg.solve(np.eye(2) - MODEL.A, MODEL.B))[0])
    assert gain == pytest.approx(1.274, abs=1e-3)  # mm per A: the model's static gain
    assert of.mm_per_unit == pytest.approx(gain, rel=1e-12)
    assert log[4] == -1.0 and math.isinf(of.convergence_mm)  # no beat: no memory yet


def test_offset_free_memory_only_when_periodic():
    of = OffsetFreeStrategy(MODEL, 0.63, DT, periodic_memory=False, disturbance="output",
                            observer_poles=(0.3, 0.35, 0.4))
    assert math.isnan(of.new_period()) and of.d_unit == "mm" and of.mm_per_unit == 1.0
    periodic = OffsetFreeStrategy(MODEL, 0.63, DT)
    for phase in range(50):
        periodic.memory.record(phase, 0.1)
    assert math.isinf(periodic.new_period())  # the first beat: nothing to compare with
    for phase in range(50):
        periodic.memory.record(phase, 0.3)
    # Moved halfway (memory_gain 0.5) from 0.1 towards 0.3: a change of 0.1 A, in mm.
    assert periodic.new_period() == pytest.approx(0.1 * periodic.mm_per_unit, rel=1e-12)
    assert periodic.summary()["last_convergence_mm"] == pytest.approx(0.1274, abs=1e-4)
