"""The MPC against active constraints (scenarios/tracking_constrained_mpc.yaml), end to end:
the active-set counts of the summary against the run file's traces, zero violations, and
the velocity back-off as what keeps the plant's velocity inside its limit."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from icpwb.cosim.config.scenario import SCENARIO_DIR, load_scenario, parse_scenario
from icpwb.cosim.run.runner import run_scenario

SCENARIO = SCENARIO_DIR / "tracking_constrained_mpc.yaml"


def _run(out, name: str, **options):
    loaded = load_scenario(SCENARIO)
    raw = dict(loaded.raw, name=name)
    raw["controller"] = dict(raw["controller"], options=dict(raw["controller"]["options"], **options))
    summary = run_scenario(parse_scenario(raw, name, loaded.base_dir), out)
    return summary, out / name / "run.h5"


@pytest.fixture(scope="module")
def shipped(fmu_dir, tmp_path_factory):
    return _run(tmp_path_factory.mktemp("constrained"), "tracking_constrained_mpc")


def test_constraints_are_active_and_never_violated(shipped):
    summary, path = shipped
    cv = summary["constraint_violations"]
    assert cv["position"] == cv["velocity"] == cv["current"] == cv["commands_clamped"] == 0
    act = summary["controller"]["active_ticks"]
    assert summary["controller"]["qp_failures"] == 0 and act["solves"] == 3000
    # the input bound, both velocity bounds and the floor bind; the position ceiling is
    # above the pulse and never does
    for name in ("current_max", "velocity_max", "velocity_min", "position_min"):
        assert act[name]["first"] > 20, name
        assert act[name]["horizon"] >= act[name]["first"], name
    assert act["position_max"] == {"horizon": 0, "first": 0}
    with h5py.File(path, "r") as f:
        u = f["controller/command.Motor.current"][:]
        v = f["traces/Motor.velocity"][:]
    # the applied command on the box, counted from the trace: the summary's u_0 count
    assert int(np.sum(u >= 1.0 - 1e-6)) == act["current_max"]["first"]
    assert int(np.sum(u <= -1.0 + 1e-6)) == act["current_min"]["first"]
    assert np.max(np.abs(u)) <= 1.0 + 1e-12
    # the plan keeps to 30 mm/s; the plant's velocity peaks above that, inside 60 mm/s
    assert 36.0 < np.max(np.abs(v)) < 60.0


def test_without_the_velocity_backoff_the_plant_breaks_the_velocity_limit(shipped, tmp_path):
    summary, _ = _run(tmp_path, "no_backoff", velocity_backoff=1.0)
    assert summary["constraint_violations"]["velocity"] > 0
