"""The paper's tracking experiment (Table II) in co-simulation, end to end on the FMUs."""
from __future__ import annotations


import numpy as np
import pytest

from control.model import IdentifiedModel
from cosim.recorder import open_run
from cosim.report import make_report
from cosim.runner import run_scenario
from cosim.scenario import SCENARIO_DIR, load_scenario, parse_scenario

SCENARIOS = SCENARIO_DIR


@pytest.fixture(scope="module")
def table(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("tracking")
    runs = {}
    for kind in ("pid", "mpc", "offset_free_mpc"):
        summary = run_scenario(load_scenario(SCENARIOS / f"tracking_{kind}.yaml"), out)
        runs[kind] = summary
    return out, runs


def test_offset_free_mpc_beats_mpc_beats_pid(table):
    _, runs = table
    nrmse = {k: s["tracking"]["nrmse_pct"] for k, s in runs.items()}
    mate = {k: s["tracking"]["mate_mm"] for k, s in runs.items()}
    print("\nTable II (simulated):", {k: (round(nrmse[k], 2), round(mate[k], 3)) for k in runs})
    assert nrmse["offset_free_mpc"] < nrmse["mpc"] < nrmse["pid"]
    assert mate["offset_free_mpc"] < mate["mpc"] < mate["pid"]
    assert nrmse["offset_free_mpc"] <= 6.0
    assert nrmse["offset_free_mpc"] <= 0.25 * nrmse["pid"]  # at least 75 % below the PID
    for s in runs.values():
        cv = s["constraint_violations"]
        assert cv["position"] == cv["velocity"] == cv["current"] == 0
        assert cv["commands_clamped"] == 0
        assert s["controller"]["beats"] >= 25 and s["controller"]["triggers_ignored"] == 0
        assert s["controller"].get("qp_failures", 0) == 0


def test_pulses_follow_the_ecg_and_the_memory_settles(table):
    out, runs = table
    with open_run(out / "tracking_offset_free_mpc" / "run.h5") as f:
        t = f["controller/time"][:]
        trig = t[f["controller/trigger"][:] > 0.5]
        conv = f["controller/d_convergence_mm"][:]
    # One trigger per beat, 27-37 ms after each R peak (t_first 0.3 s, 60 BPM), after the
    # detector's 2 s learning phase.
    beats = 0.3 + np.arange(60)
    lat = np.array([trig_i - beats[np.argmin(np.abs(beats - trig_i))] for trig_i in trig])
    assert np.all((lat > 0.0) & (lat < 0.05)) and len(trig) >= 27
    assert np.all(np.diff(trig) == pytest.approx(1.0, abs=0.011))
    assert 0 <= conv[-1] < 0.05  # the disturbance memory converged (mm)


def test_input_disturbance_model_tracks_better_than_the_output_one(fmu_dir, tmp_path, table):
    _, runs = table
    loaded = load_scenario(SCENARIOS / "tracking_offset_free_mpc.yaml")
    raw = dict(loaded.raw, name="of_output")
    options = dict(raw["controller"]["options"], disturbance="output",
                   observer_poles=[0.3, 0.35, 0.4], memory_lag=1)
    raw["controller"] = dict(raw["controller"], options=options)
    out_model = run_scenario(parse_scenario(raw, "output-variant", loaded.base_dir), tmp_path)
    assert out_model["tracking"]["mate_mm"] > runs["offset_free_mpc"]["tracking"]["mate_mm"]
    assert out_model["controller"]["disturbance_model"] == "output"


def test_the_memory_follows_another_heart_rate(fmu_dir, tmp_path):
    """Indexed by ticks since the trigger, the memory works at 90 BPM just as well."""
    loaded = load_scenario(SCENARIOS / "tracking_offset_free_mpc.yaml")
    raw = dict(loaded.raw, name="of_90bpm")
    raw["plant"] = dict(raw["plant"], fmus=dict(raw["plant"]["fmus"], Phantom={
        "path": "builtin:Phantom", "parameters": {"heart_rate": 90}}))
    s = run_scenario(parse_scenario(raw, "90bpm", loaded.base_dir), tmp_path)
    assert s["controller"]["beats"] >= 40
    assert s["tracking"]["nrmse_pct"] <= 6.0 and s["controller"]["last_convergence_mm"] < 0.01


def test_fig4_and_table2_are_drawn(table):
    out, _ = table
    made = make_report([out / f"tracking_{k}" / "run.h5" for k in ("pid", "mpc", "offset_free_mpc")],
                       out / "cmp")
    names = {p.name for p in made}
    assert {"tracking.png", "tracking.pdf", "tracking.md", "tracking.csv"} <= names
    md = (out / "cmp" / "tracking.md").read_text()
    assert md.count("| tracking_") == 3


def test_committed_model_meets_its_stated_validation():
    m = IdentifiedModel.load(SCENARIOS / "motor_model.json")
    assert m.dt == 0.01 and m.C.tolist() == [[1.0, 0.0]]
    assert m.validation_fit_pct > 85.0 and m.validation_max_error_mm < 0.25
