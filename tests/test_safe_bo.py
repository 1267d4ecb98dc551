"""Safe GP-UCB (icpwb.learning.learners.SafeUCB) on an analytic objective and constraint, its
options and plug-in, and one short safe learning run in co-simulation."""
from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError
from threadpoolctl import threadpool_limits

from icpwb.cosim import plugins
from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import SCENARIO_DIR, load_scenario, parse_scenario
from icpwb.learning.bo import UCBOptimizer
from icpwb.learning.io import IterationRow, read_table
from icpwb.learning.learners import (Constraint, SafeLearningOptions, SafeUCB, SafeUCBPlugin,
                               mean_rise_pct)

BOUNDS = [(0.0, 0.2), (0.2, 1.25)]
SEED_POINT = (0.1, 0.2)


def amplification(d, m):
    return 1.0 + 1.2 * m * np.exp(-((d - 0.08) / 0.06) ** 2)


def J(d, m):
    return -(amplification(d, m) - 2.0) ** 2  # best on the ridge m g(d) = 0.83


def rise(d, m):
    return 1.3 * m + 0.5 * d  # %: the ridge costs 1.1 % at best, so the limit of 1 % binds


def rise_constraint(limit: float = 1.0) -> Constraint:
    return Constraint("rise", limit, lambda info: info["rise"], prior_std=1.0,
                      length_scales=(0.5, 0.3), noise_std=0.05)


def constrained_optimum(ok) -> tuple[float, float, float]:
    d, m = np.meshgrid(np.linspace(0, 0.2, 801), np.linspace(0.2, 1.25, 1051))
    Jg = np.where(ok(d, m), J(d, m), -np.inf)
    i = np.argmax(Jg)
    return float(d.flat[i]), float(m.flat[i]), float(Jg.flat[i])


def learn(learner, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    for _ in range(n):
        d, m = learner.ask({"rr_s": 0.667})
        learner.tell([d, m], {"rr_s": 0.667}, J(d, m) + rng.normal(0, 0.002),
                     {"rise": rise(d, m) + rng.normal(0, 0.02), "m": m})
    return np.array(learner.X)


@pytest.mark.parametrize("seed", [0, 2])
def test_no_point_breaks_the_constraint_and_the_constrained_optimum_is_found(seed):
    d_star, m_star, J_star = constrained_optimum(lambda d, m: rise(d, m) <= 1.0)
    assert (d_star, m_star) == pytest.approx((0.0785, 0.739), abs=0.001)
    learner = SafeUCB(BOUNDS, SEED_POINT, [rise_constraint()], seed=seed)
    X = learn(learner, 20, seed)
    assert list(X[0]) == list(SEED_POINT)
    true_rise = rise(X[:, 0], X[:, 1])
    assert true_rise.max() <= 1.0
    assert true_rise.max() > 0.94  # it went up to the boundary, not just stayed put
    (d, m), _ = learner.best
    assert d == pytest.approx(d_star, abs=0.01) and m_star - 0.06 <= m <= m_star + 0.005
    assert J(d, m) >= J_star - 0.02
    state = learner.state()
    assert state["told"] == 20 and state["rise"]["observed_above_limit"] == 0
    assert state["seed_repeats"] == 0 and 0.15 < state["safe_fraction"] < 0.5


def test_plain_gp_ucb_on_the_same_problem_breaks_the_constraint():
    """The constraint is no formality: the paper's GP-UCB, blind to it, goes over."""
    plain = UCBOptimizer(BOUNDS, n_random=5, seed=0)
    rng = np.random.default_rng(0)
    with threadpool_limits(1):  # skopt's fits, 5x faster on small matrices
        for _ in range(10):
            d, m = plain.ask({})
            plain.tell([d, m], {}, J(d, m) + rng.normal(0, 0.002))
    X = np.array(plain.X)
    assert np.sum(rise(X[:, 0], X[:, 1]) > 1.0) >= 3


def test_every_constraint_is_kept():
    """A second constraint, m <= 0.6 mm, binds before the rise does. The safe set grows up
    a narrow strip at first; the expanders widen it towards the best delay."""
    cap = Constraint("m", 0.6, lambda info: info["m"], prior_std=0.6, length_scales=(0.5, 0.3),
                     noise_std=0.01)
    learner = SafeUCB(BOUNDS, SEED_POINT, [rise_constraint(), cap], seed=1)
    X = learn(learner, 15, 1)
    assert X[:, 1].max() <= 0.6 and rise(X[:, 0], X[:, 1]).max() <= 1.0
    d_star, m_star, _ = constrained_optimum(lambda d, m: (rise(d, m) <= 1.0) & (m <= 0.6))
    (d, m), _ = learner.best
    assert d == pytest.approx(d_star, abs=0.01) and m == pytest.approx(m_star, abs=0.05)
    state = learner.state()
    assert state["m"]["max_observed"] <= 0.6 and state["expansions"] >= 1


def test_with_no_safe_candidate_the_seed_is_evaluated_again():
    learner = SafeUCB(BOUNDS, SEED_POINT, [rise_constraint(0.2)], seed=0)
    learner.tell(list(SEED_POINT), {}, -0.7, {"rise": 0.4})  # the seed was not safe after all
    assert learner.ask({}) == list(SEED_POINT) and learner.state()["seed_repeats"] == 1


def test_the_rise_is_read_from_the_loops_info():
    assert mean_rise_pct({"mean_increase_mmHg": 0.15, "baseline_mean_mmHg": 15.0}) == pytest.approx(1.0)
    assert mean_rise_pct({"mean_increase_pct": 0.3, "mean_increase_mmHg": 9.0}) == 0.3
    learner = SafeUCBPlugin().make_learner(SafeLearningOptions(), seed=0)
    with pytest.raises(KeyError, match="needs 'mean_increase_mmHg' and 'baseline_mean_mmHg'"):
        learner.tell([0.1, 0.2], {}, -0.5, {"mean_increase_mmHg": 0.02, "settled": 1.0})
    assert learner.state()["told"] == 0  # nothing kept from a refused tell


def test_options():
    opts = SafeLearningOptions()
    assert opts.max_mean_rise_pct == 1.0 and opts.seed_point() == (0.1, 0.2)
    learner = SafeUCBPlugin().make_learner(SafeLearningOptions(safe_seed=(0.05, 0.3)), seed=0)
    assert learner.ask({}) == pytest.approx([0.05, 0.3])
    assert learner.constraints[0].limit == 1.0 and learner.constraints[0].prior_std == 1.0
    with pytest.raises(ValidationError, match=r"safe_seed: magnitude_mm 1.5 outside the bounds \[0.2, 1.25\]"):
        SafeLearningOptions(safe_seed=(0.05, 1.5))
    with pytest.raises(ValidationError, match="must exceed max_mean_rise_pct 1: otherwise"):
        SafeLearningOptions(beta_safe=1.0)
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        SafeLearningOptions(max_mean_rise=1.0)


def test_a_short_safe_run_in_cosimulation(fmu_dir, tmp_path, monkeypatch):
    """The scenario through the real loop and plant, 5 iterations: the safe seed first,
    every point's mean rise under 1 %, the learner's state in the summary."""
    monkeypatch.setitem(plugins._extra[plugins.LEARNERS], "safe_ucb", SafeUCBPlugin)
    loaded = load_scenario(SCENARIO_DIR / "safe_modulation_90bpm.yaml")
    raw = dict(loaded.raw, name="safe_short")
    raw["learning"] = dict(raw["learning"], iterations=5, periods=2, baseline_periods=3,
                           final_periods=3, max_settle_periods=8)
    summary = run_scenario(parse_scenario(raw, "safe_short", loaded.base_dir), tmp_path)
    assert summary["status"] == "complete" and summary["learning"]["iterations"] == 5
    with open_run(summary["run_file"]) as f:
        it = read_table(f, IterationRow)
    assert (it.delay_s[0], it.magnitude_mm[0]) == (0.1, 0.2)
    # each point against the rest just before it, as the learner was told
    rises = 100.0 * (it.mean_mmHg - it.rest_mean_mmHg) / it.rest_mean_mmHg
    assert rises.max() <= 1.0 and it.magnitude_mm.max() > 0.3  # it moved off the seed
    state = json.loads((tmp_path / "safe_short" / "summary.json").read_text())["controller"]["learner"]
    assert state["told"] == 5 and state["mean_rise_pct"]["max_observed"] == pytest.approx(rises.max())
    # The safe set grows, and icpwb report draws it from the run file.
    from icpwb.learning.io import read_posterior
    from icpwb.learning.report import safe_set_figure

    with open_run(summary["run_file"]) as f:
        safe = np.isfinite(np.asarray(read_posterior(f)[3].acquisition))
        paths = safe_set_figure(f, tmp_path / "report")
    share = safe.reshape(len(safe), -1).mean(axis=1)
    assert 0.0 < share[0] < 1.0 and share[-1] >= share[0]
    assert {p.name for p in paths} == {"safe_set.png", "safe_set.pdf"}
