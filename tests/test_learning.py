"""Reference learning: the cost, the UCB optimiser, Algorithm 1 on a stand-in tracking
controller (unit level), and short and full runs on the FMUs."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from icpwb.control.metrics import lowest_position
from icpwb.cosim.results.beats import mean_and_p2p
from icpwb.cosim.plugins import Learner, LimitView, Roles, RunContext
from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import SCENARIO_DIR, load_scenario, parse_scenario
from icpwb.learning.bo import UCBOptimizer
from icpwb.learning.cost import cost
from icpwb.learning.io import IterationRow, PeriodRow, read_info, read_posterior, read_table
from icpwb.learning.plugin import GPUCBPlugin, LearningOptions
from icpwb.learning.report import switch_dips
from wbtest_learning import FakeTracking, H5Sink, drive, icp

SCENARIOS = SCENARIO_DIR


def test_cost_on_hand_computed_beats():
    p = np.array([15.0, 15.5, 16.0, 15.0])  # mean 15.375, peak-to-peak 1.0
    assert mean_and_p2p(p) == (15.375, 1.0)
    # amp_ref 2, baseline mean 15: J = -(1 - 2)^2 - lambda * E, E = 0 + 0.25 + 1 + 0 = 1.25
    assert cost(p, 2.0, 15.0, 1.0, "sum") == pytest.approx(-1.0 - 1.25)
    assert cost(p, 2.0, 15.0, 1.0, "mean") == pytest.approx(-1.0 - 1.25 / 4)
    assert cost(p, 2.0, 15.0, 0.0, "sum") == pytest.approx(-1.0)
    assert cost(np.array([15.0, 17.0]), 2.0, 16.0, 1.0, "sum") == pytest.approx(-2.0)
    # The mean's shift itself: (15.375 - 15)^2 = 0.140625; the amplitude costs nothing.
    assert cost(p, 2.0, 15.0, 1.0, "mean_shift") == pytest.approx(-1.0 - 0.140625)
    assert cost(p, 2.0, 15.0, 1.0) == cost(p, 2.0, 15.0, 1.0, "mean_rise")  # the default
    doubled = 15.0 + np.array([-1.0, 1.0, -1.0, 1.0])  # twice the amplitude, the same mean
    assert cost(doubled, 2.0, 15.0, 1.0, "mean_shift") == 0.0
    assert cost(doubled, 2.0, 15.0, 1.0, "mean") == pytest.approx(-1.0)  # energy: below 2x
    with pytest.raises(ValueError, match="one of sum, mean, mean_shift"):
        cost(p, 2.0, 15.0, 1.0, "max")
    # Against a rest mean of 15.2 the shift is 0.175^2; the energies of the paper's E keep
    # the baseline mean.
    assert cost(p, 2.0, 15.0, 1.0, "mean_shift", rest_mean=15.2) == pytest.approx(-1.0 - 0.175 ** 2)
    # mean_rise against the rest: r = 100 * 0.175 / 15.2 %, weighed by a0 = amp_ref / 2 = 1
    assert cost(p, 2.0, 15.0, 1.0, rest_mean=15.2) == pytest.approx(-1.0 - (100 * 0.175 / 15.2) ** 2)
    assert cost(p, 2.0, 15.0, 1.0, "sum", rest_mean=15.2) == cost(p, 2.0, 15.0, 1.0, "sum")


def test_ucb_picks_the_analytic_argmax_of_a_known_posterior():
    """With a fitted GP, the next point maximises mu + beta*sigma over the candidates."""
    opt = UCBOptimizer([(0.0, 0.2), (0.2, 1.25)], beta=2.0, n_random=3, seed=3, n_candidates=3000)
    rng = np.random.default_rng(0)
    for _ in range(6):
        x = [float(rng.uniform(0, 0.2)), float(rng.uniform(0.2, 1.25))]
        opt.tell(x, {}, -((x[0] - 0.06) / 0.1) ** 2 - (x[1] - 1.0) ** 2, {})
    proposal = opt.ask()
    gx, gy = np.linspace(0, 0.2, 201), np.linspace(0.2, 1.25, 211)
    post = opt.posterior(gx, gy)
    i = np.unravel_index(np.argmax(post.acquisition), post.acquisition.shape)
    best_grid = post.acquisition[i]
    at_proposal = opt.posterior(np.array([proposal[0]]), np.array([proposal[1]])).acquisition[0, 0]
    # The proposal is (within the sampling resolution) where UCB is largest.
    assert at_proposal >= best_grid - 0.02 * (post.acquisition.max() - post.acquisition.min())
    # UCB = mean + 2 std exactly, in units of J.
    assert np.allclose(post.acquisition, post.mean + 2.0 * post.std)


def test_the_loop_finds_the_optimum_of_a_cheap_objective():
    def J(x):
        return -((x[0] - 0.07) / 0.05) ** 2 - ((x[1] - 0.9) / 0.3) ** 2 + 0.01 * np.sin(40 * x[0])

    found = []
    for seed in (1, 2, 3):
        opt = UCBOptimizer([(0.0, 0.2), (0.2, 1.25)], beta=2.0, n_random=5, seed=seed)
        for _ in range(20):
            x = opt.ask({})
            opt.tell(x, {}, J(x), {})
        found.append(opt.best[0])
        assert isinstance(opt, Learner)
        assert opt.state() == {"told": 20, "best_theta": opt.best[0], "best_J": opt.best[1]}
    for x in found:
        assert abs(x[0] - 0.07) < 0.03 and abs(x[1] - 0.9) < 0.15


SHORT = dict(iterations=6, random_points=3, periods=2, baseline_periods=3, final_periods=3,
             max_settle_periods=4)


def _attached(say=lambda text: None, **options):
    tracking = FakeTracking()
    ctx = RunContext(period=0.01, seed=7, base_dir=SCENARIOS, roles=Roles({"icp": "Brain.icp"}),
                     limits={"position": LimitView("Drive.position", 0.0, 2.6)}, say=say)
    ctrl = GPUCBPlugin().attach(tracking, LearningOptions(**(SHORT | options)), ctx)
    ctrl.reset(None)
    return ctrl, tracking


def test_algorithm_1_writes_each_iteration_as_it_finishes(tmp_path):
    """Baseline, settled and counted beats, GP snapshots and the final run, on the
    stand-in plant; each iteration's row is in the file when its line is said, so a run
    killed later keeps it."""
    f = h5py.File(tmp_path / "run.h5", "w")
    lines, rows_seen = [], []

    def say(text):
        lines.append(text)
        if text.startswith("iteration"):
            rows_seen.append(len(read_table(f, IterationRow).J))

    ctrl, tracking = _attached(say)
    ctrl.open_results(H5Sink(f))
    assert ctrl.measurements == tracking.measurements + ["Brain.icp"]
    assert ctrl.references == tracking.references and ctrl.measurement_units["Brain.icp"] == "mmHg"
    drive(ctrl, tracking)
    assert ctrl.finished and rows_seen == [1, 2, 3, 4, 5, 6]
    assert lines[0].startswith("baseline:") and lines[-1].startswith("final run at theta_best")
    blocks = ctrl.summary_blocks()
    lb, ib = blocks["learning"], blocks["icp"]
    assert lb["iterations"] == 6 and lb["complete"] and lb["unsettled_iterations"] == 0
    assert ib["baseline_mean_mmHg"] == pytest.approx(15.0, abs=0.01)
    assert ib["baseline_p2p_mmHg"] == pytest.approx(1.0, abs=0.01)
    assert ctrl.summary()["learner"]["told"] == 6 and ctrl.summary()["kind"] == "fake"

    it, per, info = read_table(f, IterationRow), read_table(f, PeriodRow), read_info(f)
    assert np.array_equal(it.iteration, np.arange(1, 7))
    assert np.all(it.settle_periods == 1) and np.all(it.counted_periods == 2)
    assert len(per.J) == 18 and per.counted.sum() == 12  # one settling beat each
    assert np.all(np.diff(per.start_s) > 0) and np.all(it.end_s > it.start_s)
    assert (info.theta_best_delay_s, info.theta_best_magnitude_mm, info.J_best) == (
        lb["theta_best"]["delay_s"], lb["theta_best"]["magnitude_mm"], lb["J_best"])
    assert info.amplification == ib["amplification"] and info.p2p_ref_mmHg == 2 * ib["baseline_p2p_mmHg"]
    assert info.beta == 2.0 and info.periods_per_iteration == 2
    assert info.baseline_end_s == it.start_s[0] and info.final_start_s < info.final_end_s
    grid_d, grid_m, snap, post = read_posterior(f)
    assert np.array_equal(snap.after_iteration, [3, 4, 5])  # fitted from the 3rd point on
    assert post.mean.shape == (3, len(grid_m), len(grid_d))
    assert np.array_equal(snap.next_delay_s, it.delay_s[3:])  # the point asked next is run
    f.close()


DRIFT = 0.002  # mmHg/s: the resting level falls as CSF drains


def drifting(t: float, shape) -> float:
    """`icp` on a resting level falling at DRIFT, the pulse adding 0.1 mmHg per mm to the mean."""
    return icp(t, shape) - DRIFT * t + 0.1 * shape.magnitude_mm


def _drift_at(end_s: np.ndarray | float, beats: int) -> np.ndarray | float:
    """Mean of 15 - DRIFT * t over the `beats` one-second beats that end at end_s: a
    beat's samples run from its start to 0.01 s before its end."""
    return 15.0 - DRIFT * (np.asarray(end_s) - beats / 2.0 - 0.005)


def test_the_rest_mean_removes_the_drift_from_the_mean_term(tmp_path):
    """On a drifting plant each iteration's rest mean is the drift line over its two
    measured rest beats, J's mean term is taken against it, and the final run's rise is
    0.1 mmHg per mm against the rest before it (the initial baseline would add the drift)."""
    f = h5py.File(tmp_path / "run.h5", "w")
    ctrl, tracking = _attached(energy="mean_shift", cost_lambda=1.0)  # the J written below
    ctrl.open_results(H5Sink(f))
    drive(ctrl, tracking, signal=drifting)
    assert ctrl.finished
    it, per, info = read_table(f, IterationRow), read_table(f, PeriodRow), read_info(f)
    assert it.rest_mean_mmHg[0] == info.baseline_mean_mmHg  # the baseline is the first rest
    # the measured rest beats: the two before the theta was requested (start_s)
    np.testing.assert_allclose(it.rest_mean_mmHg[1:], _drift_at(it.start_s[1:], 2), atol=1e-4)
    rest = it.rest_mean_mmHg[(per.iteration - 1).astype(int)]
    np.testing.assert_allclose(per.J, -(per.p2p_mmHg - info.p2p_ref_mmHg) ** 2
                               - (per.mean_mmHg - rest) ** 2, rtol=1e-12)
    assert info.rest_mean_mmHg == pytest.approx(_drift_at(info.final_start_s, 5), abs=1e-4)
    assert info.final_start_s - info.rest_start_s == pytest.approx(5.0)  # 6 beats, the first not measured
    ib = ctrl.summary_blocks()["icp"]
    m = ctrl._best().magnitude_mm
    # the first of the 3 scored final beats has the highest mean (the drift lowers the later)
    last = 15.0 - DRIFT * (info.final_end_s - 2.505) + 0.1 * m
    assert ib["max_mean_increase_vs_rest_pct"] == pytest.approx(
        100 * (last - info.rest_mean_mmHg) / info.rest_mean_mmHg, abs=1e-3)
    assert ib["max_mean_increase_pct"] < ib["max_mean_increase_vs_rest_pct"] - 100 * DRIFT * 30 / 15
    # a sine: AMP and peak-to-peak amplify alike, and it has no P2
    assert ib["amplification_amp"] == pytest.approx(ib["amplification"], rel=1e-2)
    assert ib["baseline_amp_mmHg"] == pytest.approx(0.5, rel=1e-2) and ib["actuated_p2_p1"] is None
    assert info.amplification_amp == ib["amplification_amp"]
    f.close()


def test_a_reset_makes_a_new_learner_and_repeats_the_run():
    ctrl, tracking = _attached()
    first_learner = ctrl.learner
    drive(ctrl, tracking)
    first = [(i.delay_s, i.magnitude_mm, i.J) for i in ctrl.iterations]
    ctrl.reset(None)
    assert ctrl.learner is not first_learner and not ctrl.iterations and not ctrl.finished
    drive(ctrl, tracking)
    assert [(i.delay_s, i.magnitude_mm, i.J) for i in ctrl.iterations] == first
    # The thetas are the GP-UCB's own: the same seed asked directly gives the random start.
    direct = UCBOptimizer([(0.0, 0.2), (0.2, 1.25)], beta=2.0, n_random=3, seed=7)
    assert direct.ask({}) == list(first[0][:2])


@pytest.fixture(scope="module")
def short_run(fmu_dir, tmp_path_factory):
    loaded = load_scenario(SCENARIOS / "modulation_90bpm.yaml")
    raw = dict(loaded.raw, name="learn_short")
    raw["learning"] = dict(raw["learning"], iterations=4, random_points=2, periods=2,
                           baseline_periods=3, final_periods=3, max_settle_periods=8)
    out = tmp_path_factory.mktemp("learn")
    return run_scenario(parse_scenario(raw, "short", loaded.base_dir), out), out


def test_short_learning_run_writes_its_groups_and_summary(short_run):
    summary, out = short_run
    assert summary["status"] == "complete"
    lb, ib = summary["learning"], summary["icp"]
    assert lb["iterations"] == 4 and lb["complete"]
    assert set(lb["theta_best"]) == {"delay_s", "magnitude_mm"} and "J_best" in lb
    for key in ("baseline_mean_mmHg", "baseline_p2p_mmHg", "actuated_mean_mmHg", "actuated_p2p_mmHg",
                "amplification", "max_mean_increase_pct"):
        assert key in ib and np.isfinite(ib[key])
    assert ib["baseline_mean_mmHg"] == pytest.approx(15.0, abs=0.3)
    assert ib["baseline_p2p_mmHg"] == pytest.approx(1.0, abs=0.1)
    cv = summary["constraint_violations"]
    assert cv["position"] == cv["velocity"] == cv["current"] == 0
    # The run stopped when learning was done, well before the scenario's 600 s.
    assert summary["sim_time_s"] < 100
    with open_run(summary["run_file"]) as f:
        it = read_table(f, IterationRow)
        assert it.J.shape == (4,) and np.all(np.isfinite(it.J))
        assert np.all(it.counted_periods == 2)
        assert np.all((it.delay_s >= 0) & (it.delay_s <= 0.2))
        assert np.all((it.magnitude_mm >= 0.2) & (it.magnitude_mm <= 1.25))
        assert read_table(f, PeriodRow).counted.sum() == 8
        grid_d, grid_m, snap, post = read_posterior(f)
        assert post.mean.shape == (2, len(grid_m), len(grid_d))  # GP fitted on 2 and 3 points
        assert read_info(f).amplification == pytest.approx(ib["amplification"])
        assert f["controller/iteration"][:].max() == 4


@pytest.mark.slow
@pytest.mark.parametrize("name", ["modulation_60bpm", "modulation_90bpm"])
def test_the_modulation_experiment(fmu_dir, tmp_path, name):
    """Table III in co-simulation (seed 1): 20 iterations, the amplitude doubled (the mean
    shift penalised directly), the mean kept, the piston never below the baseline."""
    summary = run_scenario(load_scenario(SCENARIOS / f"{name}.yaml"), tmp_path)
    lb, ib, cv = summary["learning"], summary["icp"], summary["constraint_violations"]
    with open_run(summary["run_file"]) as f:
        lowest = lowest_position(f, 5.0)
        dips = switch_dips(f, 5.0)
    print(f"\n{name}: amplification {ib['amplification']:.3f}, mean +"
          f"{ib['max_mean_increase_pct']:.2f} %, theta {lb['theta_best']}, lowest {lowest:.3f} mm, "
          f"{lb['unsettled_iterations']} capped, learning {lb['learning_time_s']:.0f} s of "
          f"{summary['sim_time_s']:.0f} s simulated at {summary['real_time_factor']:.0f}x real time")
    assert lb["iterations"] == 20 and lb["complete"] and lb["energy"] == "mean_shift"
    assert ib["amplification"] == pytest.approx(2.0, abs=0.05)
    assert ib["max_mean_increase_pct"] <= 1.5
    assert all(v == 0 for v in cv.values())
    assert lowest >= 0.63 - 0.05
    # No dip at switches: the first two beats after each change of the pulse included.
    assert min(dips.values()) == lowest and dips["at_switches_mm"] >= 0.63 - 0.05
    assert lb["unsettled_iterations"] <= 2 and lb["learning_time_s"] < summary["sim_time_s"]


@pytest.mark.slow
def test_the_paper_literal_configuration_runs_safely(fmu_dir, tmp_path):
    """The output form, the memory replaced every beat and kept at a new theta, the cost as
    written: it learns hardly any actuation (the waveform's own energy dominates J), and
    with the divergence guard it never leaves the position limits."""
    summary = run_scenario(load_scenario(SCENARIOS / "modulation_90bpm_paper.yaml"), tmp_path)
    lb, ctl = summary["learning"], summary["controller"]
    assert summary["status"] == "complete" and lb["iterations"] == 20 and lb["energy"] == "sum"
    assert ctl["disturbance_model"] == "output" and "guard_trips" in ctl
    assert summary["constraint_violations"]["position"] == 0
    assert summary["icp"]["amplification"] < 1.2
