"""Model Exchange FMUs (FMI 2.0 and 3.0) integrated by the master.

The FMUs are written in C by the tests (tests/c_fmus.py): `Bouncer`, a bouncing ball
with two event indicators (floor, apex), a time event (a kick at t_kick) and optional
step events, Integer and Boolean outputs; `SIPhantom`, the phantom in SI units with the
beat phase as a state and an event indicator per R peak; `TypedIO` with discrete inputs
(which may only change in event mode). Each is compared with fmpy.simulate_fmu on the
same FMU, or with its own Co-Simulation interface.
"""
from __future__ import annotations

import textwrap

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

import c_fmus
from icpwb.cosim.fmi.fmu import FMUError, FMUStepError
from icpwb.cosim.fmi.load import load_fmu
from icpwb.cosim.step.master import Master
from icpwb.cosim.fmi.me import MEInstance
from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import ScenarioError, load_scenario_text
from wbtest_scenarios import si_plant, typed_me_pair

STOP = 2.0
H = 0.001


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    work = tmp_path_factory.mktemp("me_fmus")
    out = {}
    for fmi in (2, 3):
        out[("ball", fmi)] = c_fmus.build(c_fmus.BOUNCER, work, fmi, ("me",))
        out[("phantom", fmi)] = c_fmus.build(c_fmus.SI_PHANTOM, work, fmi, ("cs", "me"))
    out["typed"] = c_fmus.build(c_fmus.TYPED_IO, work, 2, ("cs", "me"))
    return out


def ball_scenario(fmu, name, solver="", params="", duration=STOP, step=H):
    solver_line = f", solver: {solver}" if solver else ""
    text = textwrap.dedent(f"""\
        name: {name}
        duration: {duration}
        plant:
          communication_step: {step}
          fmus:
            Ball: {{path: {fmu.name}{solver_line}{params}}}
        """)
    return load_scenario_text(text, f"{name}.yaml", fmu.parent)


def run_traces(loaded, out):
    s = run_scenario(loaded, out)
    assert s["status"] == "complete", s
    with open_run(s["run_file"]) as f:
        return s, {k: f["traces"][k][:] for k in f["traces"]}


def reference(fmu, rtol, **kw):
    r = simulate_fmu(str(fmu), fmi_type="ModelExchange", stop_time=STOP, output_interval=H,
                     relative_tolerance=rtol, record_events=False, **kw)
    return r


def test_the_hand_written_me_fmus_are_valid(fmus):
    for key, path in fmus.items():
        assert validate_fmu(str(path)) == [], key


@pytest.mark.parametrize("fmi", [2, 3])
def test_cvode_matches_simulate_fmu_on_a_ball_with_state_and_time_events(fmus, tmp_path, fmi):
    fmu = fmus[("ball", fmi)]
    s, tr = run_traces(ball_scenario(fmu, f"ball{fmi}", "{method: cvode, rtol: 1.0e-8}"), tmp_path)
    ref = reference(fmu, 1e-8)
    t = tr["time"]
    assert t.shape == ref["time"].shape and np.allclose(t, ref["time"], atol=1e-12)
    # two bounces and the kick at 0.55 s in 2 s; the Integer and Boolean outputs agree
    assert tr["Ball.bounces"][-1] == ref["bounces"][-1] == 2
    assert tr["Ball.bounces"].dtype == np.int32 and tr["Ball.rising"].dtype == np.bool_
    assert np.count_nonzero(tr["Ball.bounces"] != ref["bounces"]) <= 2  # at most the event samples
    assert np.count_nonzero(tr["Ball.rising"] != ref["rising"]) <= 4
    err = np.max(np.abs(tr["Ball.h_out"] - ref["h_out"]))
    assert err < 1e-5, err
    # and both agree with the closed form: free fall from 1 m until the first bounce
    t_hit = np.sqrt(2.0 / 9.81)
    before = t < t_hit - 0.01
    np.testing.assert_allclose(tr["Ball.h_out"][before], 1.0 - 0.5 * 9.81 * t[before] ** 2, atol=1e-6)
    with open_run(s["run_file"]) as f:
        assert f["traces/Ball.h_out"].attrs["unit"] == "m"


@pytest.mark.parametrize("fmi", [2, 3])
def test_state_events_are_located_time_events_hit_exactly(fmus, fmi):
    fmu = fmus[("ball", fmi)]
    unit = load_fmu(fmu, "Ball", "me", {"method": "cvode", "rtol": 1e-10})
    try:
        assert isinstance(unit, MEInstance) and unit.label.startswith(f"FMI {fmi}.0 ME, cvode")
        unit.set_start({})
        unit.initialise(0.0)
        unit.exit_initialisation()
        assert unit.next_event == pytest.approx(0.55)
        h = unit.port(["h_out"])
        bounces = unit.port(["bounces"])
        t_hit = np.sqrt(2.0 / 9.81)  # 0.4515 s
        n = int(t_hit / H)  # step n holds the bounce
        for k in range(n):
            unit.do_step(k * H, H)
        assert bounces.get()[0] == 0
        unit.do_step(n * H, H)  # the bounce is inside this step
        assert bounces.get()[0] == 1 and unit.events["state"] >= 1
        # after the bounce at t_hit with v = -e g t_hit, h(t) = v+ (t - t_hit) - g/2 (t - t_hit)^2
        v_plus = 0.8 * 9.81 * t_hit
        dt = (n + 1) * H - t_hit
        assert h.get()[0] == pytest.approx(v_plus * dt - 0.5 * 9.81 * dt ** 2, abs=1e-8)
        for k in range(n + 1, 600):
            unit.do_step(k * H, H)
        assert unit.events["time"] == 1 and unit.next_event is None  # the kick, once
        # the kick at exactly 0.55 s: v jumps by 2 m/s (closed form through both events)
        tt = 0.6 - t_hit
        v_kick = v_plus - 9.81 * (0.55 - t_hit) + 2.0
        h_kick = v_plus * (0.55 - t_hit) - 0.5 * 9.81 * (0.55 - t_hit) ** 2
        assert h.get()[0] == pytest.approx(h_kick + v_kick * (0.6 - 0.55) - 0.5 * 9.81 * 0.05 ** 2, abs=1e-7)
        assert tt > 0
    finally:
        unit.close()


@pytest.mark.parametrize("method, step, tol", [("rk4", 1e-4, 2e-3), ("euler", 5e-5, 3e-3)])
def test_fixed_step_methods_converge_to_the_same_trajectory(fmus, tmp_path, method, step, tol):
    fmu = fmus[("ball", 2)]
    _, tr = run_traces(ball_scenario(fmu, f"ball_{method}", f"{{method: {method}, step: {step}}}"), tmp_path)
    ref = reference(fmu, 1e-8)
    assert tr["Ball.bounces"][-1] == 2
    # no root location: an event lands at the end of its sub-step
    assert np.max(np.abs(tr["Ball.h_out"] - ref["h_out"])) < tol


def test_step_events_are_handled_after_completed_integrator_steps(fmus, tmp_path):
    """rk4 with 0.1 ms sub-steps: 10 completed integrator steps per 1 ms communication
    step, plus one where the time event at t_kick = 0.5505 s splits a sub-step; every
    1000th asks for event mode."""
    fmu = fmus[("ball", 3)]
    loaded = ball_scenario(fmu, "steps", "{method: rk4, step: 1.0e-4}",
                           ", parameters: {step_every: 1000, t_kick: 0.5505}")
    m = Master(loaded)
    try:
        from icpwb.cosim.results.recorder import Recorder

        rec = Recorder(tmp_path / "steps.h5", {})
        m.run(rec)
        rec.close("complete")
        unit = m.units[0]
        assert unit.events["step"] == 20 and unit.events["time"] == 1
        assert m.bus[m.index["Ball.step_events"]] == 20  # the FMU counted the same events
    finally:
        m.close()
    _, tr = run_traces(ball_scenario(fmu, "steps_cvode", "{method: cvode}", ", parameters: {step_every: 50}"),
                       tmp_path)
    assert tr["Ball.step_events"][-1] > 0  # CVode steps one at a time when the FMU needs the call


@pytest.mark.parametrize("fmi", [2, 3])
def test_me_phantom_with_an_event_per_beat_matches_simulate_fmu(fmus, tmp_path, fmi):
    fmu = fmus[("phantom", fmi)]
    text = textwrap.dedent(f"""\
        name: phantom_me{fmi}
        duration: 3.0
        roles: {{icp: Brain.p_icp, ecg: Brain.ecg_V}}
        plant:
          communication_step: 0.001
          fmus:
            Brain: {{path: {fmu.name}, interface: me, solver: {{rtol: 1.0e-8}}}}
          inputs: {{Brain.heart_rate: 1.25}}
        """)
    s, tr = run_traces(load_scenario_text(text, "p.yaml", fmu.parent), tmp_path)
    ref = simulate_fmu(str(fmu), fmi_type="ModelExchange", stop_time=3.0, output_interval=0.001,
                       relative_tolerance=1e-8, record_events=False, start_values={"heart_rate": 1.25})
    # R peaks at 0.3 + k / 1.25 s: beats counts them (a state event each)
    assert tr["Brain.beats"][-1] == ref["beats"][-1] == 4
    assert np.count_nonzero(tr["Brain.beats"] != ref["beats"]) <= 4
    assert np.array_equal(tr["Brain.odd_beat"], tr["Brain.beats"] % 2 == 1)
    # ICP is recorded in mmHg (the role's unit), simulate_fmu gives Pa; within 100 x rtol
    np.testing.assert_allclose(tr["Brain.p_icp"], ref["p_icp"] / c_fmus.MMHG, rtol=1e-6, atol=0)
    np.testing.assert_allclose(tr["Brain.ecg_V"], ref["ecg_V"] * 1e3, rtol=0, atol=1e-6)
    assert s["icp"]["channel"] == "Brain.p_icp" and s["icp"]["beats"] == 3
    assert s["icp"]["mean_mmHg"] == pytest.approx(15.0, abs=0.02)


def test_fmi3_cs_and_fmi2_me_of_the_same_phantom_agree_in_co_simulation(fmus, fmu_dir, tmp_path):
    """The phantom as FMI 3.0 Co-Simulation (internal RK4) and as FMI 2.0 Model Exchange
    (the master's CVode), each coupled to the built-in balloon at 1 ms."""
    means = {}
    for label, fmu, extra in (("cs3", fmus[("phantom", 3)], ""),
                              ("me2", fmus[("phantom", 2)], ", interface: me")):
        s, tr = run_traces(si_plant(fmu, f"agree_{label}", extra, duration=10.0, position=0.9, seed=0),
                           tmp_path)
        means[label] = (s["icp"]["mean_mmHg"], s["icp"]["beat_p2p_mmHg"], tr)
    (m_cs, a_cs, tr_cs), (m_me, a_me, tr_me) = means["cs3"], means["me2"]
    assert abs(m_cs - m_me) < 0.05 and abs(a_cs - a_me) < 0.05
    assert m_cs > 15.2  # the balloon at 0.9 mm raised the mean
    assert np.max(np.abs(tr_cs["Brain.p_icp"] - tr_me["Brain.p_icp"])) < 0.01
    # beats (R peaks at 0.3 + k s) agree away from the event instants
    assert np.array_equal(tr_cs["Brain.beats"][50::100], tr_me["Brain.beats"][50::100])


def test_discrete_inputs_change_in_event_mode(fmus, tmp_path):
    """A (Co-Simulation) feeds B (Model Exchange) Integer, Boolean and Enumeration values
    that change every step: each change is set in event mode at the step's start."""
    fmu = fmus["typed"]
    loaded = typed_me_pair(fmu, 0.02)
    m = Master(loaded)
    m.close()
    s, tr = run_traces(loaded, tmp_path)
    k = np.arange(21)
    np.testing.assert_array_equal(tr["A.n_out"], 3 + k)
    np.testing.assert_array_equal(tr["B.n_out"], 3 + k)  # ME: no completed steps counted, n_out = n_in
    np.testing.assert_array_equal(tr["B.b_out"], (k % 2) == 0)
    np.testing.assert_array_equal(tr["B.x_out"], k.astype(float))  # continuous Real input


def test_solver_settings_are_validated(fmus, tmp_path):
    fmu = fmus[("ball", 2)]
    with pytest.raises(ScenarioError, match=r"plant\.fmus\.Ball\.solver: .*step applies to the fixed-step"):
        ball_scenario(fmu, "bad", "{method: cvode, step: 0.001}")
    with pytest.raises(ScenarioError, match=r"plant\.fmus\.Ball\.solver\.method: Input should be 'cvode', "
                                            r"'euler' or 'rk4'"):
        ball_scenario(fmu, "bad", "{method: radau}")
    cs_only = fmus[("phantom", 2)]
    text = textwrap.dedent(f"""\
        name: cs_solver
        duration: 0.1
        plant:
          fmus:
            Brain: {{path: {cs_only.name}, interface: cs, solver: {{rtol: 1.0e-6}}}}
        """)
    with pytest.raises(FMUError, match=r"solver settings apply to Model Exchange only"):
        Master(load_scenario_text(text, "c.yaml", cs_only.parent))


def test_cvode_failure_names_the_fmu_and_the_time(fmus, tmp_path):
    fmu = fmus[("ball", 2)]
    loaded = ball_scenario(fmu, "tiny", "{method: cvode, max_step: 1.0e-7, max_num_steps: 500}")
    with pytest.raises(FMUStepError, match=r"^Ball: CVode failed at t=4\.99\d*e-05 s: more than 500 "
                                           r"internal steps in one communication step"):
        m = Master(loaded)
        try:
            from icpwb.cosim.results.recorder import Recorder

            rec = Recorder(tmp_path / "tiny.h5", {})
            try:
                m.run(rec)
            finally:
                rec.close("failed")
        finally:
            m.close()


def test_the_fixed_step_formulas_are_rk4_and_euler():
    """One sub-step of x' = lam x is the Taylor polynomial of exp(lam dt) to 4th order (RK4)
    and to 1st (Euler), and the derivatives are taken at t0, t0 + dt/2 (twice), t0 + dt;
    for x' = t (no x) RK4 is Simpson's rule: exact."""
    from icpwb.cosim.fmi.me import fixed_step

    lam, dt, x0 = np.array([-3.0, 0.5]), 0.1, np.array([2.0, -1.0])
    times = []

    def linear(t, x):
        times.append(t)
        return lam * x

    z = lam * dt
    np.testing.assert_allclose(fixed_step(linear, 0.4, x0, dt, True),
                               x0 * (1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24), rtol=1e-15)
    assert times == [0.4, 0.4 + dt / 2, 0.4 + dt / 2, 0.4 + dt]
    np.testing.assert_allclose(fixed_step(linear, 0.0, x0, dt, False), x0 * (1 + z), rtol=1e-15)
    x = fixed_step(lambda t, x: np.array([t]), 1.0, np.array([0.0]), 0.5, True)
    assert x[0] == pytest.approx((1.5 ** 2 - 1.0) / 2, rel=1e-15)
