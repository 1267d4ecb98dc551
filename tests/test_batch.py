"""Batches: sweeps expand into runs, one supervised process each; a crashed or hung run
fails alone; a signal stops the batch at once; re-runs skip exactly what is complete."""
from __future__ import annotations

import json
import os
import shutil
import signal
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from icpwb.cosim.run.batch import plan, run_batch
from icpwb.cosim.cli import main
from icpwb.cosim.results.recorder import open_run, run_status
from fault_fmus import (alive, build_faulty_fmu, kill_all, pids_in, processes_with_env, start,
                        wait_until, write_scenario)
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


# ------------------------------------------------------------------ faults in a batch
# Real C FMUs that crash or hang (tests/fault_fmus.py), each run supervised in its own
# process: a fault ends its own run only.
@pytest.fixture(scope="module")
def faulty_fmu(tmp_path_factory) -> Path:
    return build_faulty_fmu(tmp_path_factory.mktemp("faulty_fmu"))


def strict_json(path: Path) -> dict:
    def refuse(token):
        raise AssertionError(f"{path} holds {token}: not strict JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_a_segfault_fails_alone_in_a_batch_of_four(faulty_fmu, tmp_path, executor):
    kinds = {"a": "none", "b": "segfault", "c": "none", "d": "none"}
    paths = [write_scenario(tmp_path / f"{name}.yaml", faulty_fmu, kind) for name, kind in kinds.items()]
    items = plan(paths, tmp_path / "out")
    seen = []
    results = run_batch(items, jobs=2, executor=executor, on_result=seen.append)
    assert [r.status for r in results] == ["complete", "failed", "complete", "complete"]
    assert sorted(r.name for r in seen) == ["a", "b", "c", "d"]
    crashed = results[1]
    assert crashed.error == "Crashy: FMU crashed (SIGSEGV) in doStep at t=1.50 s"
    summary = strict_json(tmp_path / "out" / "b" / "summary.json")
    assert summary["status"] == "failed" and "SIGSEGV" in summary["error"]
    assert run_status(tmp_path / "out" / "b" / "run.h5") == "failed"
    for r in results[::2] + results[3:]:
        assert r.summary["status"] == "complete"
        with open_run(tmp_path / "out" / r.name / "run.h5") as f:
            assert f["traces/time"].shape == (2001,)
    again = run_batch(items, jobs=2, executor=executor)
    assert [r.status for r in again] == ["skipped", "failed", "skipped", "skipped"]


def test_a_hung_run_fails_alone(faulty_fmu, tmp_path):
    paths = [write_scenario(tmp_path / "hung.yaml", faulty_fmu, "spin", fault_time=0.5),
             write_scenario(tmp_path / "fine.yaml", faulty_fmu, duration=5.0)]
    t0 = time.monotonic()
    results = run_batch(plan(paths, tmp_path / "out"), jobs=2, watchdog_s=2.0)
    assert time.monotonic() - t0 < 30
    assert [r.status for r in results] == ["failed", "complete"]
    assert results[0].error == "watchdog: Crashy (doStep) did not return within 2 s at t=0.50 s"


@pytest.mark.parametrize("sig, reason", [(signal.SIGTERM, "terminated by SIGTERM"),
                                         (signal.SIGINT, "interrupted by Ctrl-C")])
def test_a_signal_stops_a_batch_quickly_and_leaves_no_process(faulty_fmu, tmp_path, sig, reason):
    """Two runs going (one hung in an FMU, one healthy), one queued; then the signal."""
    paths = [write_scenario(tmp_path / "hung.yaml", faulty_fmu, "hang", fault_time=0.5, duration=60.0),
             write_scenario(tmp_path / "busy.yaml", faulty_fmu, duration=50000.0),  # minutes
             write_scenario(tmp_path / "queued.yaml", faulty_fmu)]
    pidfile, hang, marker = tmp_path / "pids", tmp_path / "hanging", f"icpwb-test-{uuid.uuid4().hex}"
    out = tmp_path / "out"
    proc = start(["-m", "icpwb.cosim.cli", "batch", *map(str, paths), "--jobs", "2", "--out", str(out)],
                 tmp_path, FAULTY_FMU_PIDFILE=str(pidfile), FAULTY_FMU_HANGFILE=str(hang),
                 ICPWB_TEST_MARKER=marker)
    try:
        def both_going():
            if not hang.exists() or len(set(pids_in(pidfile))) < 2:
                return False
            try:
                with open_run(out / "busy" / "run.h5") as f:
                    return f["traces/time"].shape[0] >= 2000
            except Exception:
                return False
        assert wait_until(both_going, 60), proc.stderr.read() if proc.poll() is not None else ""
        assert len(processes_with_env(marker)) >= 3  # the batch and its two runs at least
        t0 = time.monotonic()
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
        assert time.monotonic() - t0 < 15  # 5 s grace for the hung run, then its record
        assert proc.returncode == 130, stderr
        hung = strict_json(out / "hung" / "summary.json")
        assert hung["status"] == "interrupted"
        assert hung["error"] == (f"{reason}; the run did not stop within 5 s (Crashy in doStep) "
                                 f"and was killed at t=0.50 s")
        busy = strict_json(out / "busy" / "summary.json")
        assert busy["status"] == "interrupted" and busy["error"] == reason  # stopped cleanly
        assert run_status(out / "hung" / "run.h5") == run_status(out / "busy" / "run.h5") == "interrupted"
        assert not (out / "queued").exists()  # cancelled before it started
        rows = {line.split()[0]: line.split()[1] for line in stdout.splitlines()[1:] if len(line.split()) > 1}
        assert rows.get("hung") == rows.get("busy") == "interrupted" and rows.get("queued") == "cancelled"
        assert wait_until(lambda: not processes_with_env(marker), 5), processes_with_env(marker)
        assert not any(alive(p) for p in pids_in(pidfile))
    finally:
        proc.kill()
        kill_all(processes_with_env(marker))


def test_an_edited_scenario_or_fmu_is_run_again(faulty_fmu, tmp_path):
    fmu = tmp_path / "fmus" / "FaultyStep.fmu"
    fmu.parent.mkdir()
    shutil.copy(faulty_fmu, fmu)
    path = tmp_path / "edit.yaml"

    def batch(u: float) -> str:
        write_scenario(path, fmu, u=u)
        (res,) = run_batch(plan([path], tmp_path / "out"))
        return res.status

    def good_y():
        with open_run(tmp_path / "out" / "edit" / "run.h5") as f:
            return f["traces/Good.y"][-1]

    assert batch(1.0) == "complete" and good_y() == pytest.approx(2.0)
    assert batch(1.0) == "skipped"
    assert batch(2.0) == "complete" and good_y() == pytest.approx(4.0)  # same name, other value
    assert batch(2.0) == "skipped"
    build_faulty_fmu(tmp_path / "rebuilt", extra_files={"documentation/note.txt": "rebuilt"})
    shutil.copy(tmp_path / "rebuilt" / "FaultyStep.fmu", fmu)  # same behaviour, other bytes
    assert batch(2.0) == "complete"
    assert batch(2.0) == "skipped"
    # A summary that claims another scenario is not trusted either.
    summary = tmp_path / "out" / "edit" / "summary.json"
    summary.write_text(json.dumps(json.loads(summary.read_text()) | {"scenario_sha256": "0" * 64}))
    assert batch(2.0) == "complete"


def test_a_stop_ends_a_dask_batch_too(faulty_fmu, tmp_path, monkeypatch):
    """On Dask (a local cluster of one single-threaded worker): the running task's run is
    stopped (forwarded, grace, kill), the queued one returns 'cancelled' at once."""
    import threading

    from icpwb.cosim.run.supervisor import StopRequest

    hang = tmp_path / "hanging"
    paths = [write_scenario(tmp_path / "hung.yaml", faulty_fmu, "hang", fault_time=0.5, duration=60.0),
             write_scenario(tmp_path / "queued.yaml", faulty_fmu)]
    stop = StopRequest()
    threading.Thread(target=lambda: wait_until(hang.exists, 60) and stop.set(signal.SIGTERM),
                     daemon=True).start()
    monkeypatch.setenv("FAULTY_FMU_HANGFILE", str(hang))
    t0 = time.monotonic()
    results = run_batch(plan(paths, tmp_path / "out"), jobs=1, executor="dask", stop=stop,
                        grace_s=1.0)
    assert stop.is_set() and time.monotonic() - t0 < 60
    assert [r.status for r in results] == ["interrupted", "cancelled"]
    assert results[0].error == ("terminated by SIGTERM; the run did not stop within 1 s "
                                "(Crashy in doStep) and was killed at t=0.50 s")
    assert run_status(tmp_path / "out" / "hung" / "run.h5") == "interrupted"
    assert not (tmp_path / "out" / "queued").exists()


def test_dask_without_an_address_starts_jobs_single_threaded_workers(fmu_dir, tmp_path, worker_path,
                                                                    monkeypatch):
    """`--executor dask` alone is Client() as Dask users know it: a LocalCluster, here of
    `jobs` workers with one thread each (each run is a process of its own anyway)."""
    import distributed

    started = []

    class Spy(distributed.LocalCluster):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            started.append(sorted(w["nthreads"] for w in self.scheduler_info["workers"].values()))

    monkeypatch.setattr(distributed, "LocalCluster", Spy)
    path = write(PARKED, tmp_path / "lc.yaml", noise=0.05, extra=SWEEP)
    results = run_batch(plan([path], tmp_path / "out"), jobs=3, executor="dask")
    assert [r.status for r in results] == ["complete"] * 4
    assert started == [[1, 1, 1]]
