"""Batches: sweeps expand into runs, one process each; re-runs skip what is complete."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from cosim.batch import plan, run_batch
from cosim.cli import main
from cosim.recorder import open_run
from wbtest_scenarios import PARKED, write

TESTS = Path(__file__).parent

SWEEP = """sweep:
  plant.fmus.Phantom.parameters.heart_rate: [60, 90]
  seed: [1, 2]
"""


@pytest.fixture
def worker_path(monkeypatch):
    """Spawned workers import the test controllers from here."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))


def icp(run_dir: Path) -> np.ndarray:
    with open_run(run_dir / "run.h5") as f:
        return f["traces/Phantom.icp"][:]


def test_local_batch_runs_the_grid_and_skips_complete_runs(fmu_dir, tmp_path, worker_path):
    path = write(PARKED, tmp_path / "grid.yaml", noise=0.05, extra=SWEEP)
    items = plan([path], tmp_path / "out")
    assert [i.name for i in items] == ["grid-heart_rate=60-seed=1", "grid-heart_rate=60-seed=2",
                                       "grid-heart_rate=90-seed=1", "grid-heart_rate=90-seed=2"]
    results = run_batch(items, jobs=2)
    assert [r.status for r in results] == ["complete"] * 4
    beats = [r.summary["icp"]["beats"] for r in results]
    assert beats[0] < beats[2]  # 90 BPM gives more beats in the same 2 s
    again = run_batch(items, jobs=2)
    assert [r.status for r in again] == ["skipped"] * 4
    # An interrupted (or killed) run is redone; the others stay skipped.
    victim = tmp_path / "out" / items[1].name / "summary.json"
    summary = json.loads(victim.read_text())
    victim.write_text(json.dumps(summary | {"status": "interrupted"}))
    third = run_batch(items, jobs=1)
    assert [r.status for r in third] == ["skipped", "complete", "skipped", "skipped"]


def test_dask_gives_the_same_traces_as_local(fmu_dir, tmp_path, worker_path):
    from distributed import LocalCluster

    path = write(PARKED, tmp_path / "dk.yaml", noise=0.05, extra=SWEEP)
    local = run_batch(plan([path], tmp_path / "local"), jobs=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        dask = run_batch(plan([path], tmp_path / "dask"), executor="dask", address=cluster.scheduler_address)
    assert [r.status for r in local] == [r.status for r in dask] == ["complete"] * 4
    for r in local:
        assert np.array_equal(icp(tmp_path / "local" / r.name), icp(tmp_path / "dask" / r.name))


def test_batch_cli_reports_failures_and_exits_nonzero(fmu_dir, tmp_path, worker_path, capsys):
    good = write(PARKED, tmp_path / "good.yaml")
    bad = write(PARKED.replace("builtin:Phantom", "missing/Phantom.fmu"), tmp_path / "bad.yaml")
    code = main(["batch", str(good), str(bad), "--out", str(tmp_path / "out"), "--jobs", "2"])
    out, err = capsys.readouterr()
    assert code == 1
    assert "good" in out and "complete" in out and "bad" in out and "failed" in out
    assert "1 of 2 runs complete" in out
    assert "1 run(s) did not complete: bad" in err
