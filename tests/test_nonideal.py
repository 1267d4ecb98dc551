"""The drive-train and balloon non-idealities (Motor.mo, Balloon.mo) against analytic cases,
stepping the built FMUs, and the controller timing (icpwb.cosim.step.timing)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from fmu_helpers import run_fmu
from icpwb.cosim.config.scenario import ScenarioError, load_scenario_text
from icpwb.cosim.step.timing import TickTiming, tick_timing

K_FORCE, DAMPING, F_C, V_C = 10.0, 50.0, 2.0, 5.0  # Motor.mo defaults


def const(v: float):
    return lambda t: v


@pytest.fixture(scope="module")
def motor(fmu_dir):
    return fmu_dir / "Motor.fmu"


@pytest.fixture(scope="module")
def balloon(fmu_dir):
    return fmu_dir / "Balloon.fmu"


def test_defaults_leave_the_motor_ideal(motor):
    """At the defaults the piston is the motor side, the encoder reads it exactly and the
    motor's current is the command."""
    r = run_fmu(motor, {"current": const(0.3)}, ["position", "piston", "encoder", "applied"], 0.5, 0.001)
    assert r["position"][-1] > 0.7
    assert np.array_equal(r["piston"], r["position"]) and np.array_equal(r["encoder"], r["position"])
    assert np.all(r["applied"][1:] == 0.3)


@pytest.mark.parametrize("i, f_s", [(0.35, 0.0), (0.35, 1.5), (0.05, 1.0)])
def test_friction_at_the_terminal_velocity(motor, i, f_s):
    """At a constant current and no load the motor settles where the friction law
    (viscous + (Coulomb + Stribeck excess)*tanh) equals the motor force."""
    v_s = 3.0
    force = K_FORCE * i

    def law(v):
        return DAMPING * v / 1000 + (F_C + f_s * math.exp(-(v / v_s) ** 2)) * math.tanh(v / V_C) - force

    v_end = brentq(law, 0.0, 1000.0)
    r = run_fmu(motor, {"current": const(i)}, ["velocity", "friction"], 2.0, 0.01,
                {"F_stribeck": f_s, "v_stribeck": v_s})
    assert r["velocity"][-1] == pytest.approx(v_end, rel=1e-6)
    assert r["friction"][-1] == pytest.approx(force, rel=1e-6)


def test_backlash_dead_band(motor):
    """Driven forward, then backward at the same constant current, with no load: the nut
    leads the piston by half the play plus the contact's compression k_force*i/k_contact,
    so the two steady offsets differ by the play plus twice that compression."""
    b, k_c, i = 0.05, 200.0, 0.3
    par = {"backlash": b, "k_contact": k_c, "solver.step": 1e-4}
    gap = {}
    for sign in (1, -1):
        r = run_fmu(motor, {"current": const(sign * i)}, ["position", "piston"], 1.0, 0.01, par)
        gap[sign] = r["position"][-1] - r["piston"][-1]
    assert gap[1] - gap[-1] == pytest.approx(b + 2 * K_FORCE * i / k_c, abs=1e-5)
    assert gap[1] == pytest.approx(b / 2 + K_FORCE * i / k_c, abs=1e-5)


def test_encoder_quantisation_step(motor):
    """The encoder reads the nearest multiple of q_encoder, never more than q/2 away, and
    a sweep of the stroke visits each count in turn."""
    q = 0.05
    r = run_fmu(motor, {"current": const(0.25)}, ["position", "encoder"], 0.5, 0.001, {"q_encoder": q})
    counts = r["encoder"] / q
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    assert np.all(np.abs(r["encoder"] - r["position"]) <= q / 2 + 1e-12)
    steps = np.unique(np.round(np.diff(counts[r["position"] > 0.7])))
    assert set(steps) <= {0.0, 1.0} and r["position"][-1] - r["position"][0] > 10 * q


def test_current_loop_lag_time_constant(motor):
    """The current in the motor follows a step of the command as 1 - exp(-t/tau)."""
    tau, i = 0.002, 0.5
    r = run_fmu(motor, {"current": const(i)}, ["applied"], 0.01, 0.0005,
                {"tau_current": tau, "solver.step": 1e-4})
    expected = i * (1 - np.exp(-r["time"] / tau))
    assert np.allclose(r["applied"], expected, atol=1e-6 * i)


def test_leak_rate(balloon):
    """The leaked volume is the integral of G_leak times the line pressure."""
    g = 1e-4
    r = run_fmu(balloon, {"position": const(1.0), "icp": const(15.0)}, ["pressure", "leaked"],
                5.0, 0.001, {"G_leak": g})
    assert r["leaked"][-1] > 0.005
    integral = np.concatenate([[0.0], np.cumsum(np.diff(r["time"]) * 0.5 * (r["pressure"][1:] + r["pressure"][:-1]))])
    assert np.allclose(r["leaked"], g * integral, atol=1e-3 * r["leaked"][-1])


def test_hysteresis_builds_up_as_dahl(balloon):
    """While the balloon fills, the hysteresis pressure approaches P_hyst as
    P_hyst - (P_hyst - h0)*exp(-(V - V0)/V_hyst) from any (V0, h0) on the way; emptying
    swings it to -P_hyst, so the loop's branches lie 2*P_hyst apart."""
    p_h, v_h = 1.0, 0.02
    fill = lambda t: 0.63 + 0.5 * min(t, 1.0) - 0.5 * max(t - 1.0, 0.0)  # noqa: E731 (up then down, 0.5 mm/s)
    r = run_fmu(balloon, {"position": fill, "icp": const(15.0)}, ["volume", "hysteresis"],
                2.0, 0.001, {"P_hyst": p_h, "V_hyst": v_h})
    i0 = 100  # t = 0.1 s: the balloon has unfolded and fills from here on
    up = (r["time"] > 0.1) & (r["time"] < 0.95)
    assert np.all(np.diff(r["volume"][i0:950]) > 0)
    h0, v0 = r["hysteresis"][i0], r["volume"][i0]
    expected = p_h - (p_h - h0) * np.exp(-(r["volume"][up] - v0) / v_h)
    assert np.allclose(r["hysteresis"][up], expected, atol=0.01 * p_h)
    assert r["hysteresis"][-1] == pytest.approx(-p_h, abs=0.02)


def test_tick_timing_delay_and_jitter():
    """One tick of delay puts the previous command on the bus (the start values first);
    jitter moves ticks late by whole steps within the bound, reproducibly per seed."""
    t = TickTiming(ticks=10, h=0.001, delay_ticks=1, jitter_steps=0, seed=3)
    start = np.array([0.1])
    assert t.applied(np.array([1.0]), start) is start
    assert t.applied(np.array([2.0]), start)[0] == 1.0
    steps = []
    for seed in (5, 5, 6):
        j = TickTiming(ticks=10, h=0.001, delay_ticks=0, jitter_steps=3, seed=seed)
        s = []
        for k in range(10000):
            nominal = j.take(k)
            if nominal is not None:
                s.append(k)
                assert nominal == pytest.approx((len(s) - 1) * 0.01)
        steps.append(s)
    late = np.array(steps[0]) - 10 * np.arange(len(steps[0]))
    assert steps[0] == steps[1] != steps[2]
    assert set(late) == {0, 1, 2, 3} and len(steps[0]) == 1000


SCENARIO = """
name: t
duration: 1.0
plant:
  fmus: {{Motor: {{path: builtin:Motor}}}}
controller: {{type: none, period: 0.01, timing: {timing}}}
"""


def test_timing_off_and_bad_jitter():
    """The defaults make no TickTiming; a jitter off the step grid or up to the period is refused."""
    loaded = load_scenario_text(SCENARIO.format(timing="{}"))
    assert tick_timing(loaded.scenario.controller.timing, 10, 0.001, 0) is None
    with pytest.raises(ScenarioError, match="jitter_s 0.0005 s is not a whole multiple"):
        load_scenario_text(SCENARIO.format(timing="{jitter_s: 0.0005}"))
    with pytest.raises(ScenarioError, match="jitter_s 0.01 s is not below controller.period"):
        load_scenario_text(SCENARIO.format(timing="{jitter_s: 0.01}"))


@pytest.mark.parametrize("delay, jitter", [(1, 0.0), (0, 0.003), (1, 0.003)])
def test_master_applies_commands_as_the_timing_says(fmu_dir, tmp_path, delay, jitter):
    """The plain loop, driven by the recorded commands where controller.timing puts them
    (each from its tick's late step, one tick later with the delay), gives the master's
    traces to the last bit; the measurement is that of the late step."""
    from icpwb.cosim.fmi.fmu import FMUInstance
    from icpwb.cosim.results.recorder import open_run
    from icpwb.cosim.run.runner import run_scenario
    from icpwb.cosim.step.baseline import PLANT
    from icpwb.cosim.step.plain import run_coupled
    from wbtest_scenarios import THREE_FMU, scenario

    text = THREE_FMU.replace("  class: wbtest_controllers:Hold\n",
                             f"  class: wbtest_controllers:Hold\n  timing: {{{{delay_ticks: {delay}, jitter_s: {jitter}}}}}\n")
    s = run_scenario(scenario(text, tmp_path, duration=1.0, seed=4), tmp_path)
    with open_run(s["run_file"]) as f:
        position = f["traces/Motor.position"][:]
        command = f["controller/command.Motor.current"][:]
        measured = f["controller/measured.Motor.position"][:]
        tick_time = f["controller/time"][:]
    clock = TickTiming(10, 0.001, 0, int(round(jitter / 0.001)), 4)
    steps = [k for k in range(1000) if clock.take(k) is not None]
    assert np.allclose(tick_time, 0.01 * np.arange(len(steps)))  # the nominal times
    assert np.array_equal(measured, position[steps])  # sampled at the late step (no noise)
    applied = np.zeros(1001)  # the bus's command at each step (start value 0)
    for n, k in enumerate(steps):
        if n + delay < len(steps):
            applied[steps[n + delay]:] = command[n]
    units = [FMUInstance(fmu_dir / f"{n}.fmu", n) for n in ("Motor", "Balloon", "Phantom")]
    ref = run_coupled(units, PLANT, 1.0, 0.001, [("Motor", "position")],
                      drive=lambda t, row: {("Motor", "current"): applied[int(round(t / 0.001))]})
    for u in units:
        u.close()
    assert np.array_equal(position, ref["Motor.position"])
    assert position[-1] > 0.9
