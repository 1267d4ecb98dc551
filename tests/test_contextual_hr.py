"""Learning over heart rates: scenarios/contextual_hr.yaml end to end (issue 12's
acceptance), the schedule's options, and its figures from the run file."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from pydantic import ValidationError

from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import SCENARIO_DIR, ScenarioError, load_scenario, parse_scenario
from icpwb.learning.io import read_table
from icpwb.learning.learners import ContextualLearningOptions
from icpwb.learning.report import contextual_figure
from icpwb.learning.schedule import EvaluationRow, evaluation_entries

STAGES = [{"label": "a", "heart_rate_bpm": 60, "iterations": 3},
          {"label": "b", "heart_rate_bpm": [70, 95], "ramp_s": 10}]


@pytest.fixture(scope="module")
def run(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("ctx")
    return run_scenario(load_scenario(SCENARIO_DIR / "contextual_hr.yaml"), out)


def _score(amplification: float, rise_pct: float, lam: float = 1.0) -> float:
    """The scenario's cost on a stage's figures: J / a0^2 = -(A - 2)^2 - lambda r^2."""
    return -(amplification - 2.0) ** 2 - lam * rise_pct ** 2


def test_the_context_pays_at_a_rate_never_trained(run):
    assert run["status"] == "complete" and run["learning"]["complete"]
    entries = run["learning"]["evaluation"]
    assert [e["label"] for e in entries] == ["train 60 BPM", "train 150 BPM", "unseen 120 BPM",
                                             "unseen 90 BPM"]
    assert [e["trained"] for e in entries] == [True, True, False, False]
    assert [e["extra_iterations"] for e in entries] == [0, 0, 0, 0]  # truly unseen
    assert run["learning"]["iterations"] == 36  # 20 + 16, none at the evaluated rates
    by = {e["label"]: e for e in entries}
    for label, rate in (("unseen 120 BPM", 120.0), ("unseen 90 BPM", 90.0)):
        lo, hi = by[label]["heart_rate_bpm"]
        assert rate - 3 < lo <= hi < rate + 3, label  # every beat pulsed: no trigger swallowed
    # the rate matters: theta* of 60 BPM raises the mean over 3x more at 150 BPM
    assert by["train 150 BPM"]["non_contextual_max_mean_increase_pct"] > \
        3 * by["train 60 BPM"]["non_contextual_max_mean_increase_pct"]
    # at 120 BPM, never trained, the recommended pulse beats theta*(60 BPM) on the cost:
    # a smaller pulse with a lower mean rise
    u = by["unseen 120 BPM"]
    ours = _score(u["amplification"], u["max_mean_increase_pct"])
    theirs = _score(u["non_contextual_amplification"], u["non_contextual_max_mean_increase_pct"])
    assert ours > theirs + 0.2, (ours, theirs)
    assert u["max_mean_increase_pct"] < u["non_contextual_max_mean_increase_pct"] - 0.3
    assert u["magnitude_mm"][1] < run["learning"]["theta_first"]["magnitude_mm"]
    for e in entries:
        assert 0.0 <= e["delay_s"][0] <= e["delay_s"][1] <= 0.22, e
    assert all(v == 0 for v in run["constraint_violations"].values()), run["constraint_violations"]


def test_the_loop_sets_the_rate_at_most_as_fast_as_the_slew(run):
    with h5py.File(run["run_file"]) as f:
        t, hr = f["controller/time"][:], f["controller/command.Phantom.heart_rate"][:]
    steps = np.abs(np.diff(hr)) / np.diff(t)
    assert hr[0] == 60.0 and hr.max() == 150.0
    assert steps.max() <= 3.0 + 1e-6  # BPM/s: the slew


def test_the_entries_and_the_figure_come_back_from_the_file(run, tmp_path):
    with open_run(run["run_file"]) as f:
        rows = read_table(f, EvaluationRow)
        stages = json.loads(f[EvaluationRow.PATH].attrs["stages"])
        assert evaluation_entries(rows, stages) == run["learning"]["evaluation"]
        paths = contextual_figure(f, tmp_path)
    assert {p.name for p in paths} == {"contextual_learning.png", "contextual_learning.pdf"}


@pytest.mark.parametrize("change, message", [
    ({"iterations": 4}, "iterations (4) must equal the schedule's total (3)"),
    ({"schedule": [dict(STAGES[0], iterations=0), STAGES[1]], "iterations": 0}, "greater than or equal to 1"),
    ({"schedule": [STAGES[0], dict(STAGES[1], heart_rate_bpm=200)]}, "outside heart_rate_bpm"),
    ({"schedule": [STAGES[0], dict(STAGES[1], label="a")]}, "labels must be unique"),
    ({"schedule": [STAGES[0], dict(STAGES[1], heart_rate_bpm=[70, 300])]}, "outside 20..250 BPM"),
    ({"schedule": [STAGES[0], dict(STAGES[1], extra_iterations=2)], "iterations": 5},
     "only for an evaluated constant rate"),
    ({"schedule": [STAGES[0], dict(STAGES[1], heart_rate_bpm=80, extra_iterations=6)], "iterations": 9},
     "less than or equal to 5"),
])
def test_bad_schedules_are_refused(change, message):
    data = {"iterations": 3, "random_points": 2, "schedule": STAGES} | change
    with pytest.raises(ValidationError, match=message.replace("(", r"\(").replace(")", r"\)")):
        ContextualLearningOptions.model_validate(data)


def test_a_schedule_needs_the_heart_rate_role(fmu_dir, tmp_path):
    loaded = load_scenario(SCENARIO_DIR / "contextual_hr.yaml")
    raw = dict(loaded.raw)
    raw["roles"] = {k: v for k, v in raw["roles"].items() if k != "heart_rate"}
    with pytest.raises(ScenarioError, match="heart_rate"):
        run_scenario(parse_scenario(raw, "x.yaml", loaded.base_dir), tmp_path)
