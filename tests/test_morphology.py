"""Learning the waveform's shape: the cost's waveform targets (icpwb.learning.cost), the
N-D pulse space from the scenario's bounds (icpwb.learning.plugin, bo), refusals of bad
subsets and bounds, and a short real learning run with a 3-D pulse."""
from __future__ import annotations

import math

import numpy as np
import pytest

from icpwb.cosim.config.scenario import SCENARIO_DIR, ScenarioError, load_scenario, parse_scenario
from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.run.runner import run_scenario
from icpwb.learning import bo
from icpwb.learning.cost import (MISSING_RATIO_ERROR, PAPER_TARGETS, Target, beat_amp,
                                 beat_metrics, cost, target_cost)
from icpwb.learning.io import IterationRow, read_table
from icpwb.learning.plugin import GPUCBPlugin, LearningOptions

DT = 0.01


def two_peak_beat() -> np.ndarray:
    """A 1 s beat at 100 Hz: foot 10 mmHg at 0.05 s, P1 = 12 at 0.2 s, a notch of 11 at
    0.3 s, P2 = 13 at 0.45 s, back to 10 at the end (piecewise linear)."""
    t = np.arange(100) * DT
    return np.interp(t, [0.0, 0.05, 0.2, 0.3, 0.45, 0.99], [10.2, 10.0, 12.0, 11.0, 13.0, 10.1])


# ------------------------------------------------------------------ the target functions
def test_amp_of_a_sine_is_its_amplitude():
    t = np.arange(80) * DT  # 0.8 s beat, 75 BPM
    p = 12.0 + 0.7 * np.sin(2 * np.pi * t / 0.8 + 0.4) + 0.2 * np.sin(4 * np.pi * t / 0.8)
    assert beat_amp(p, DT) == pytest.approx(0.7, abs=1e-3)  # the 2nd harmonic does not count


def test_beat_metrics_of_a_hand_built_beat():
    p = two_peak_beat()
    m = beat_metrics(p, DT)
    assert m["p2p"] == pytest.approx(3.0)  # 13 - 10
    assert m["p2_p1"] == pytest.approx((13.0 - 10.0) / (12.0 - 10.0))  # 1.5
    assert m["mean"] == pytest.approx(p.sum() / 100)


def test_weighted_targets_by_hand():
    p = two_peak_beat()
    base = {"mean": 11.0, "p2p": 1.25, "amp": 0.5}
    amp = beat_amp(p, DT)
    targets = (Target("p2p", 2.0, 0.5), Target("p2_p1", 1.0, 4.0), Target("amp", 3.0, 2.0))
    mean = p.mean()
    expected = -(0.5 * (3.0 - 2.5) ** 2 + 4.0 * (1.5 - 1.0) ** 2 + 2.0 * (amp - 1.5) ** 2) \
        - 0.3 * (mean - 11.0) ** 2
    assert target_cost(p, DT, targets, base, lam=0.3, energy="mean_shift") == pytest.approx(expected, rel=1e-12)
    # lambda * mean of the squared deviation: the 'mean' energy
    e_mean = np.mean((p - 11.0) ** 2)
    assert target_cost(p, DT, targets[1:2], base, lam=2.0, energy="mean") == \
        pytest.approx(-4.0 * 0.25 - 2.0 * e_mean)


def test_the_paper_target_is_the_paper_cost():
    rng = np.random.default_rng(5)
    p = 15 + rng.normal(0, 0.4, 67)
    base = {"mean": 15.1, "p2p": 0.9, "amp": 0.3}
    for energy in ("sum", "mean", "mean_shift", "mean_rise"):
        assert target_cost(p, DT, PAPER_TARGETS, base, 1.0, energy) == \
            cost(p, 1.8, 15.1, 1.0, energy)


def test_a_beat_without_p1_p2_costs_the_missing_error():
    p = np.linspace(10.0, 12.0, 60)  # a ramp: no peaks
    assert math.isnan(beat_metrics(p, DT)["p2_p1"])
    J = target_cost(p, DT, (Target("p2_p1", 1.0, 3.0),), {"mean": p.mean()}, lam=1.0, energy="mean_shift")
    assert J == pytest.approx(-3.0 * MISSING_RATIO_ERROR ** 2)


@pytest.mark.parametrize("args, message", [
    (("p3", 1.0), "target metric must be one of p2p, amp, p2_p1, got 'p3'"),
    (("amp", 0.0), "target amp: value must be a finite number > 0, got 0.0"),
    (("amp", 2.0, float("nan")), "target amp: weight must be a finite number > 0"),
])
def test_bad_targets_are_refused(args, message):
    with pytest.raises(ValueError, match=f"^{message}"):
        Target(*args)


# ------------------------------------------------------------------ the N-D space
def _options(**section) -> LearningOptions:
    return LearningOptions(**section)


def test_the_space_follows_the_scenario_bounds():
    opts = _options(learn=["up_s", "delay_s", "neg_magnitude_mm"], up_s=[0.0, 0.1],
                    neg_magnitude_mm=[0.0, 0.2], delay_s=[0.05, 0.25], iterations=30)
    assert opts.free_parameters() == ("delay_s", "up_s", "neg_magnitude_mm")  # theta's order
    assert opts.bounds() == [(0.05, 0.25), (0.0, 0.1), (0.0, 0.2)]
    learner = GPUCBPlugin().make_learner(opts, seed=4)
    assert learner.bounds == opts.bounds()
    assert learner.n_random == 7 and learner.beta == pytest.approx(2.0 * math.sqrt(1.5))
    assert learner.gp.length_bounds == (0.1, 5.0) and learner.n_candidates == 10000
    lo, hi = np.array(opts.bounds()).T
    for k in range(9):  # 7 random points, then GP-UCB points
        x = learner.ask({})
        assert len(x) == 3 and np.all((lo <= x) & (x <= hi))
        learner.tell(x, {}, -float(np.sum((np.array(x) - 0.1) ** 2)))
    assert learner.model is not None


def test_the_paper_space_keeps_the_paper_settings():
    opts = _options()
    assert opts.free_parameters() == ("delay_s", "magnitude_mm")
    learner = GPUCBPlugin().make_learner(opts, seed=1)
    ref = bo.UCBOptimizer([(0.0, 0.2), (0.2, 1.25)], beta=2.0, n_random=5, seed=1)
    assert (learner.beta, learner.n_random, learner.n_candidates, learner.gp.length_bounds) == \
        (ref.beta, ref.n_random, ref.n_candidates, ref.gp.length_bounds)
    assert [learner.ask({}) for _ in range(3)] == [ref.ask({}) for _ in range(3)]
    given = GPUCBPlugin().make_learner(_options(learn=["delay_s", "magnitude_mm", "rise_s"],
                                                rise_s=[0.02, 0.1], beta=1.5, random_points=4), 1)
    assert (given.beta, given.n_random) == (1.5, 4)  # a scenario's own settings win


@pytest.mark.parametrize("section, message", [
    ({"learn": ["delay_s", "width_s"]}, "learn: unknown pulse parameter 'width_s'"),
    ({"learn": ["delay_s", "delay_s"]}, "learn: a parameter is listed twice"),
    ({"learn": ["rise_s"]}, r"learn: rise_s is learnt but has no bounds \(set learning.rise_s"),
    ({"fall_s": [0.02, 0.1]}, "fall_s: bounds given but fall_s is not in learn"),
    ({"learn": ["rise_s"], "rise_s": [0.0, 0.1]}, "rise_s: lower bound 0.0 must be > 0"),
    ({"learn": ["up_s"], "up_s": [0.1, 0.05]}, "up_s: lower bound 0.1 must be below upper bound 0.05"),
    ({"learn": []}, "at least 1 item"),
    ({"targets": [{"metric": "p2p_ratio", "value": 1.0}]}, "'p2p', 'amp' or 'p2_p1'"),
    ({"targets": [{"metric": "amp", "value": -2.0}]}, "greater than 0"),
])
def test_bad_subsets_and_bounds_are_refused_in_one_line(section, message):
    loaded = load_scenario(SCENARIO_DIR / "modulation_90bpm.yaml")
    raw = dict(loaded.raw, learning=dict(loaded.raw["learning"], **section))
    with pytest.raises(ScenarioError, match=message) as err:
        parse_scenario(raw, "m.yaml", loaded.base_dir)
    assert "\n" not in str(err.value) and str(err.value).startswith("m.yaml: learning")


@pytest.mark.parametrize("section, message", [
    ({"learn": ["delay_s", "magnitude_mm", "up_s"], "up_s": [0.0, 0.1]},
     r"learning.learn: this learner learns \['delay_s', 'magnitude_mm'\] only"),
    ({"targets": [{"metric": "amp", "value": 2.0}]},
     "learning.targets: this learner scores the paper's cost only"),
])
def test_a_two_d_learner_refuses_a_shape(section, message):
    loaded = load_scenario(SCENARIO_DIR / "safe_modulation_90bpm.yaml")
    raw = dict(loaded.raw, learning=dict(loaded.raw["learning"], **section))
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(raw, "s.yaml", loaded.base_dir)


def test_ucb_finds_the_optimum_of_a_known_3d_function():
    """GP-UCB with the 3-D settings on a smooth function with its maximum inside the box."""
    opt = np.array([0.12, 0.7, 0.05])
    bounds = [(0.0, 0.2), (0.2, 1.25), (0.02, 0.1)]
    s = bo.dimension_settings(3)
    learner = bo.UCBOptimizer(bounds, beta=s.beta, n_random=s.n_random, seed=2,
                              n_candidates=s.n_candidates, length_bounds=s.length_bounds,
                              local_fraction=s.local_fraction)
    scale = np.array([hi - lo for lo, hi in bounds])
    f = lambda x: -float(np.sum(((np.array(x) - opt) / scale) ** 2))  # noqa: E731
    for _ in range(25):
        x = learner.ask({})
        learner.tell(x, {}, f(x))
    assert learner.best[1] > -0.01  # within 0.1 of the box (rms) of the optimum


# ------------------------------------------------------------------ a real run
def test_a_short_learning_run_with_a_3d_pulse(fmu_dir, tmp_path):
    loaded = load_scenario(SCENARIO_DIR / "modulation_90bpm.yaml")
    raw = dict(loaded.raw, name="learn_3d")
    raw["learning"] = dict(raw["learning"], iterations=4, random_points=3, periods=2,
                           baseline_periods=3, final_periods=3, max_settle_periods=8,
                           learn=["delay_s", "magnitude_mm", "rise_s"], rise_s=[0.03, 0.12],
                           targets=[{"metric": "amp", "value": 2.0},
                                    {"metric": "p2_p1", "value": 1.0, "weight": 0.5}])
    summary = run_scenario(parse_scenario(raw, "short", loaded.base_dir), tmp_path)
    assert summary["status"] == "complete"
    lb, icp = summary["learning"], summary["icp"]
    assert lb["iterations"] == 4 and lb["complete"]
    assert set(lb["theta_best"]) == {"delay_s", "magnitude_mm", "rise_s"}
    assert 0.03 <= lb["theta_best"]["rise_s"] <= 0.12
    assert icp["free_parameters"] == ["delay_s", "magnitude_mm", "rise_s"]
    assert np.isfinite(icp["amplification_amp"]) and icp["amplification_amp"] > 0
    with open_run(summary["run_file"]) as f:
        it = read_table(f, IterationRow)
        assert np.all((it.rise_s >= 0.03) & (it.rise_s <= 0.12)) and len(set(it.rise_s)) == 4
        assert np.all(it.fall_s == 0.06) and np.all(np.isfinite(it.J))  # not learnt: the scenario's
        assert f["learning/iterations"].attrs["free_parameters"] == "delay_s,magnitude_mm,rise_s"
        # The pulse applied has the rise asked: the reference's time strictly between
        # baseline and peak on its way up, in the last counted beat of each iteration.
        ref = f["controller/reference_mm"][:]
        k, counted = f["controller/iteration"][:], f["controller/counted"][:]
        for row in range(4):
            sel = (k == row + 1) & (counted == 1)
            r = ref[sel]
            peak = 0.63 + it.magnitude_mm[row]
            rising = np.diff(r) > 1e-9
            assert r.max() == pytest.approx(peak, abs=1e-6)
            # rising ticks per beat (two beats counted): rise/dt, give or take the two
            # ticks that straddle the ramp's ends
            assert rising.sum() / 2 * 0.01 == pytest.approx(it.rise_s[row], abs=0.02)


@pytest.mark.slow
def test_morphology_nph_brings_p2_p1_to_one(fmu_dir, tmp_path):
    """The shipped scenario's acceptance (seed 1): complete, P2/P1 within 0.05 of 1.0 at the
    final run, a mean rise of at most 1.5 % against the rest, no violations, <= 40 iterations;
    P2/P1 starts above 1 (the nph pattern) and the final run's AMP stays near the baseline's."""
    summary = run_scenario(load_scenario(SCENARIO_DIR / "morphology_nph.yaml"), tmp_path)
    icp, lb = summary["icp"], summary["learning"]
    assert summary["status"] == "complete" and lb["complete"] and lb["iterations"] <= 40
    assert abs(icp["actuated_p2_p1"] - 1.0) <= 0.05
    assert icp["baseline_p2_p1"] > 1.03
    assert icp["max_mean_increase_vs_rest_pct"] <= 1.5
    assert all(v == 0 for v in summary["constraint_violations"].values())
    assert 0.9 < icp["amplification_amp"] < 1.2


def test_an_iteration_table_without_the_pulse_columns_reads_them_as_nan(tmp_path):
    """A run file written before the pulse columns existed still reads; a file that lacks
    a column without a default does not."""
    import h5py

    old = ("iteration", "delay_s", "magnitude_mm", "start_s", "J", "settle_periods",
           "counted_periods", "settled", "end_s", "p2p_mmHg", "mean_mmHg")
    with h5py.File(tmp_path / "old.h5", "w") as f:
        for name in old:
            f[f"{IterationRow.PATH}/{name}"] = np.arange(3.0)
    with h5py.File(tmp_path / "old.h5", "r") as f:
        rows = read_table(f, IterationRow)
        assert np.array_equal(rows.delay_s, [0.0, 1.0, 2.0])
        assert rows.rise_s.shape == (3,) and np.all(np.isnan(rows.rise_s))
    with h5py.File(tmp_path / "old.h5", "a") as f:
        del f[f"{IterationRow.PATH}/delay_s"]
    with h5py.File(tmp_path / "old.h5", "r") as f:
        assert read_table(f, IterationRow) is None
