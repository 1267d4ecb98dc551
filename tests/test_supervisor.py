"""Supervised runs: a child process runs the simulation, the parent always ends the record.

The faults come from a real hand-written C FMU (tests/third_party/faulty_step.c, built by
tests/fault_fmus.py) in real processes: a NULL-pointer write, abort(), exit(3), an
endless loop in doStep. Each case checks the one-line error, summary.json (strict
JSON), the run file's status and that every flushed sample is still readable.
"""
from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from icpwb.cosim.results.recorder import open_run, run_info, run_status
from icpwb.cosim.run.runner import RunFailed, run_scenario
from icpwb.cosim.config.scenario import load_scenario_text
from icpwb.cosim.run import process
from icpwb.cosim.run.supervisor import (FORWARD, GRACE_OVER, WAIT, WATCHDOG, Limits, StopRequest,
                                        Watch, decide, fmt_time, run_supervised)
from icpwb.cosim.step.master import HB_CONTROLLER, HB_OTHER
from fault_fmus import (SUPERVISED, alive, build_faulty_fmu, faulty_scenario, kill_all, pids_in,
                        start, wait_until, write_scenario)


@pytest.fixture(scope="module")
def faulty_fmu(tmp_path_factory) -> Path:
    return build_faulty_fmu(tmp_path_factory.mktemp("faulty_fmu"))


@pytest.fixture(params=["forkserver", "subprocess"])
def start_method(request, monkeypatch) -> str:
    """Both ways a child starts: forked by the preloaded forkserver (the default), or a
    fresh interpreter (inside daemonic processes such as Dask's nanny workers)."""
    monkeypatch.setenv("ICPWB_SUPERVISOR_START", request.param)
    assert process.start_method() == request.param
    return request.param


def load(name: str, fmu: Path, base: Path, kind: str = "none", **kw):
    return load_scenario_text(faulty_scenario(name, fmu, kind, **kw), f"{name}.yaml", base)


def strict_json(path: Path) -> dict:
    """summary.json must be strict JSON: no NaN or Infinity tokens."""
    def refuse(token):
        raise AssertionError(f"{path} holds {token}: not strict JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


def traces(run_dir: Path) -> dict[str, np.ndarray]:
    with open_run(run_dir / "run.h5") as f:
        return {k: f["traces"][k][:] for k in f["traces"]}


def test_time_format():
    assert fmt_time(1.5) == "1.50" and fmt_time(0.851) == "0.851" and fmt_time(0.0) == "0.00"


# ------------------------------------------------------------------ the watch decision, no processes
def looks(hbs_and_times, stops=lambda t: (0, signal.SIGTERM), limits=Limits(2.0, 5.0)):
    """The actions `decide` takes over a sequence of (heartbeat, clock) readings."""
    state, actions = Watch(since=0.0), []
    for hb, now in hbs_and_times:
        state, decision = decide(state, hb, now, stops(now), limits)
        actions.append((decision.action, decision.signum))
    return state, actions


def test_the_watchdog_fires_once_a_call_outlasts_it():
    stuck = (1.2, 1.0, 1200.0, 1.0)  # FMU 1 in doStep, 1200 steps done, for ever
    _, actions = looks([(stuck, 0.0), (stuck, 1.0), (stuck, 2.0), (stuck, 2.01)])
    assert [a for a, _ in actions] == [WAIT, WAIT, WAIT, WATCHDOG]  # more than 2 s, not 2 s
    controller = (0.5, HB_CONTROLLER, 500.0, 1.0)  # a controller tick counts as a call too
    assert looks([(controller, 0.0), (controller, 2.5)])[1][-1] == (WATCHDOG, None)


def test_the_watchdog_times_calls_not_runs_nor_setup():
    steps = [((k * 1e-3, 1.0, float(k), 1.0), 0.5 * k) for k in range(100)]  # 50 s, each look a step on
    assert {a for a, _ in looks(steps)[1]} == {WAIT}
    what = [((1.0, float(k % 2), 1000.0, 1.0), 0.5 * k) for k in range(100)]  # FMU 0, FMU 1, ...
    assert {a for a, _ in looks(what)[1]} == {WAIT}
    setup = (0.0, HB_OTHER, 0.0, 0.0)  # loading FMUs, building the controller: no watchdog
    assert {a for a, _ in looks([(setup, t) for t in (0.0, 10.0, 100.0)])[1]} == {WAIT}


def test_a_stop_is_forwarded_once_per_request_then_the_grace_period_ends():
    running = [((t * 1e-3, 0.0, float(t), 1.0), t) for t in range(12)]  # steps go on: no watchdog
    requests = {1: (1, signal.SIGINT), 3: (2, signal.SIGTERM)}  # Ctrl-C at 1 s, a second at 3 s

    def stops(now):
        return max((v for k, v in requests.items() if k <= now), default=(0, signal.SIGTERM))

    state, actions = looks(running, stops, Limits(60.0, 5.0))
    assert actions[:6] == [(WAIT, None), (FORWARD, signal.SIGINT), (WAIT, None),
                           (FORWARD, signal.SIGTERM), (WAIT, None), (WAIT, None)]
    # the grace period runs from the first stop (1 s): over at 6 s, whatever came later
    assert actions[6] == (GRACE_OVER, None) and state.stop_signum == signal.SIGINT
    assert state.kill_at == 6.0 and state.forwarded == 2


def test_a_supervised_run_records_what_a_direct_run_records(faulty_fmu, tmp_path, start_method):
    seen: list[float] = []
    supervised = run_supervised(load("same", faulty_fmu, tmp_path), tmp_path / "sup",
                                progress=seen.append)
    direct = run_scenario(load("same", faulty_fmu, tmp_path), tmp_path / "direct")
    assert supervised["status"] == direct["status"] == "complete"
    assert "supervisor" not in supervised  # the child's own record, untouched
    assert supervised == strict_json(tmp_path / "sup" / "same" / "summary.json")
    volatile = {"wall_time_s", "real_time_factor", "run_file", "controller_timing_us"}
    assert {k: v for k, v in supervised.items() if k not in volatile} == \
        {k: v for k, v in direct.items() if k not in volatile}
    a, b = traces(tmp_path / "sup" / "same"), traces(tmp_path / "direct" / "same")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert a["time"].size == 2001 and np.allclose(a["Good.y"], a["time"], atol=1e-9)
    # progress is driven from the heartbeat, in this thread, and reaches the end
    assert seen and all(x < y for x, y in zip(seen, seen[1:])) and seen[-1] >= 1.99


@pytest.mark.parametrize("kind, death", [("segfault", "FMU crashed (SIGSEGV)"),
                                         ("abort", "FMU crashed (SIGABRT)"),
                                         ("exit", "FMU ended the run process (exit code 3)")])
def test_a_crashing_fmu_fails_the_run_and_keeps_the_flushed_data(faulty_fmu, tmp_path, kind, death,
                                                                start_method):
    loaded = load(kind, faulty_fmu, tmp_path, kind, fault_time=1.5)
    with pytest.raises(RunFailed) as info:
        run_supervised(loaded, tmp_path)
    error = f"Crashy: {death} in doStep at t=1.50 s"  # Crashy is second in stepping order
    assert str(info.value) == f"{kind}: failed: {error}"
    assert info.value.status == "failed"
    run = tmp_path / kind
    summary = strict_json(run / "summary.json")
    assert summary == info.value.summary
    assert summary["status"] == "failed" and summary["error"] == error
    assert summary["scenario"] == kind and summary["run_file"] == str(run / "run.h5")
    assert summary["supervisor"]["heartbeat"]["running"] == "Crashy"
    assert summary["supervisor"]["heartbeat"]["time_s"] == pytest.approx(1.5)
    assert summary["supervisor"]["exit"] == {"segfault": "SIGSEGV", "abort": "SIGABRT", "exit": 3}[kind]
    # The file is marked failed in place, and holds every block flushed before the crash
    # (blocks of 1 s: the samples at 0 ... 0.999 s).
    assert summary["supervisor"]["run_file"] == "marked in place"
    with open_run(run / "run.h5") as f:
        info = run_info(f)
    assert info["status"] == "failed" and info["error"] == error and info["ended_by"] == "supervisor"
    assert run_status(run / "run.h5") == "failed"
    t = traces(run)
    assert t["time"].size == 1000 and summary["recorded_time_s"] == pytest.approx(0.999)
    assert summary["sim_time_s"] == pytest.approx(1.5)  # the time it reached, as the batch table shows
    assert np.allclose(t["Good.y"], t["time"], atol=1e-9) and np.all(np.isfinite(t["Crashy.y"]))


def test_the_watchdog_ends_an_fmu_that_never_returns(faulty_fmu, tmp_path, start_method):
    pidfile, spinning = tmp_path / "pids", tmp_path / "spinning"
    loaded = load("spin", faulty_fmu, tmp_path, "spin", fault_time=1.2, duration=5.0)
    with pytest.raises(RunFailed) as info:
        run_supervised(loaded, tmp_path, watchdog_s=2.0,
                       env={"FAULTY_FMU_PIDFILE": str(pidfile), "FAULTY_FMU_HANGFILE": str(spinning)})
    # from the spin's start (the file it creates; the process start-up, seconds on a
    # loaded machine, not counted) to the record written
    elapsed = time.time() - spinning.stat().st_mtime
    try:
        error = "watchdog: Crashy (doStep) did not return within 2 s at t=1.20 s"
        assert str(info.value) == f"spin: failed: {error}"
        assert 2.0 < elapsed < 10.0
        summary = strict_json(tmp_path / "spin" / "summary.json")
        assert summary["status"] == "failed" and summary["error"] == error
        assert summary["supervisor"]["ended_by"] == "watchdog"
        assert run_status(tmp_path / "spin" / "run.h5") == "failed"
        assert summary["supervisor"]["run_file"] == "marked in place"
        assert traces(tmp_path / "spin")["time"].size == 1000
        pids = set(pids_in(pidfile))  # both FMU instances live in the run's process
        assert len(pids) == 1 and not any(alive(p) for p in pids)  # the spinning one is gone
    finally:
        kill_all(pids_in(pidfile))


def test_the_watchdog_times_calls_not_runs(faulty_fmu, tmp_path, monkeypatch):
    """A run far longer than the watchdog completes: only a call that does not return
    counts. (The Python loop: the compiled one steps this tiny plant at 0.5 us a step,
    too fast for a run to outlast the watchdog; tests/test_ckernel.py has its own
    watchdog test.)"""
    monkeypatch.setenv("ICPWB_MASTER", "python")
    t0 = time.monotonic()
    summary = run_supervised(load("long", faulty_fmu, tmp_path, duration=300.0), tmp_path,
                             watchdog_s=0.5)
    assert summary["status"] == "complete" and time.monotonic() - t0 > 1.0
    assert summary["master_loop"] == "python"
    assert traces(tmp_path / "long")["time"].size == 300001


def test_the_watchdog_comes_from_the_scenario(faulty_fmu, tmp_path):
    loaded = load("wd", faulty_fmu, tmp_path, "spin", fault_time=0.3, plant_extra="watchdog_s: 1.5")
    assert loaded.scenario.plant.watchdog_s == 1.5
    with pytest.raises(RunFailed, match=r"^wd: failed: watchdog: Crashy \(doStep\) did not return "
                                        r"within 1\.5 s at t=0\.30 s$"):
        run_supervised(loaded, tmp_path)


def test_a_stop_request_ends_a_hung_run_as_interrupted(faulty_fmu, tmp_path):
    """From another thread (as in a batch): forwarded, then killed after the grace period."""
    import threading

    hang = tmp_path / "hanging"
    stop = StopRequest()
    loaded = load("stopped", faulty_fmu, tmp_path, "hang", fault_time=1.2, duration=5.0)
    out: dict = {}

    def run():
        try:
            run_supervised(loaded, tmp_path, grace_s=1.0, stop=stop,
                           env={"FAULTY_FMU_HANGFILE": str(hang)})
        except RunFailed as exc:
            out["exc"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    assert wait_until(hang.exists, 30)
    t0 = time.monotonic()
    stop.set(signal.SIGTERM)
    thread.join(30)
    assert not thread.is_alive() and time.monotonic() - t0 < 10
    exc = out["exc"]
    assert exc.status == "interrupted"
    assert str(exc) == ("stopped: interrupted: terminated by SIGTERM; the run did not stop within "
                        "1 s (Crashy in doStep) and was killed at t=1.20 s")
    assert strict_json(tmp_path / "stopped" / "summary.json")["status"] == "interrupted"
    assert run_status(tmp_path / "stopped" / "run.h5") == "interrupted"


def test_sigterm_ends_a_hung_supervised_run_within_the_grace_period(faulty_fmu, tmp_path, start_method):
    path = write_scenario(tmp_path / "hung.yaml", faulty_fmu, "hang", fault_time=1.2, duration=60.0)
    pidfile, hang = tmp_path / "pids", tmp_path / "hanging"
    proc = start(["-c", SUPERVISED, str(path), str(tmp_path / "out"), "2"], tmp_path,
                 FAULTY_FMU_PIDFILE=str(pidfile), FAULTY_FMU_HANGFILE=str(hang),
                 ICPWB_SUPERVISOR_START=start_method)
    try:
        assert wait_until(hang.exists, 60), proc.stderr.read() if proc.poll() is not None else ""
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t0
        assert proc.returncode == 130, err
        assert 2.0 <= elapsed < 10.0  # the grace period, then the kill and the record
        assert err.strip() == ("hung: interrupted: terminated by SIGTERM; the run did not stop "
                               "within 2 s (Crashy in doStep) and was killed at t=1.20 s")
        run = tmp_path / "out" / "hung"
        summary = strict_json(run / "summary.json")
        assert summary["status"] == "interrupted" and summary["supervisor"]["ended_by"] == "stop"
        assert run_status(run / "run.h5") == "interrupted"
        assert traces(run)["time"].size == 1000
        assert not any(alive(p) for p in pids_in(pidfile))
    finally:
        proc.kill()
        kill_all(pids_in(pidfile))


@pytest.mark.parametrize("sig, reason", [(signal.SIGINT, "interrupted by Ctrl-C"),
                                         (signal.SIGTERM, "terminated by SIGTERM")])
def test_a_forwarded_signal_stops_a_healthy_run_cleanly(faulty_fmu, tmp_path, sig, reason):
    """The child gets the signal and records 'interrupted' itself, file closed properly."""
    # minutes of wall time: the signal arrives while it steps, however fast the machine
    path = write_scenario(tmp_path / "long.yaml", faulty_fmu, duration=50000.0)
    proc = start(["-c", SUPERVISED, str(path), str(tmp_path / "out"), "5"], tmp_path)
    h5 = tmp_path / "out" / "long" / "run.h5"
    try:
        def stepping():
            try:
                with open_run(h5) as f:
                    return f["traces/time"].shape[0] >= 3000
            except Exception:
                return False
        assert wait_until(stepping, 60)
        t0 = time.monotonic()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
        assert time.monotonic() - t0 < 5.0  # stopped by itself, not killed after the 5 s grace
        assert err.strip() == f"long: interrupted: {reason}"
        summary = strict_json(h5.parent / "summary.json")
        assert summary["status"] == "interrupted" and "supervisor" not in summary
        with open_run(h5) as f:
            info = run_info(f)
            assert info["status"] == "interrupted" and info["error"] == reason
            assert "ended_by" not in info  # the child closed its file itself
            assert f["traces/time"].shape[0] > 3000
    finally:
        proc.kill()


def test_the_run_dies_with_its_supervisor(faulty_fmu, tmp_path, start_method):
    """SIGKILL to the supervisor (no chance to clean up): the child stops, a hung one is ended."""
    path = write_scenario(tmp_path / "orphan.yaml", faulty_fmu, "hang", fault_time=0.5)
    pidfile, hang = tmp_path / "pids", tmp_path / "hanging"
    proc = start(["-c", SUPERVISED, str(path), str(tmp_path / "out"), "5"], tmp_path,
                 FAULTY_FMU_PIDFILE=str(pidfile), FAULTY_FMU_HANGFILE=str(hang),
                 ICPWB_SUPERVISOR_START=start_method)
    try:
        assert wait_until(hang.exists, 60)
        (child,) = set(pids_in(pidfile))
        assert alive(child) and child != proc.pid
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        assert wait_until(lambda: not alive(child), 5), "the run outlived its supervisor"
    finally:
        proc.kill()
        kill_all(pids_in(pidfile))


# ------------------------------------------------------------------ icpwb identify
def identify_args(scenario: Path, runs: Path):
    import argparse

    from icpwb.control.identify import add_command

    parser = argparse.ArgumentParser()
    add_command(parser.add_subparsers())
    return parser.parse_args(["identify", str(scenario), "--runs", str(runs)])


def test_identify_reports_a_crashing_plant_as_run_does(faulty_fmu, tmp_path, capsys):
    """`icpwb identify` runs its excitation supervised: a segfault in the plant is the
    supervisor's one-line error and exit code 1, with the run file marked failed."""
    scenario = write_scenario(tmp_path / "excite.yaml", faulty_fmu, "segfault", fault_time=1.5)
    args = identify_args(scenario, tmp_path / "runs")
    assert args.func(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "icpwb: error: excite: failed: Crashy: FMU crashed (SIGSEGV) in doStep at t=1.50 s"
    run = tmp_path / "runs" / "excite"
    assert run_status(run / "run.h5") == "failed"
    summary = strict_json(run / "summary.json")
    assert summary["supervisor"]["exit"] == "SIGSEGV" and summary["supervisor"]["run_file"] == "marked in place"
    assert not (run / "model.json").exists()


def test_sigterm_to_identify_with_a_hung_plant_is_exit_130(faulty_fmu, tmp_path):
    """The same grace period and record as `icpwb run` (the CLI's default grace: 5 s)."""
    scenario = write_scenario(tmp_path / "stuck.yaml", faulty_fmu, "hang", fault_time=0.5, duration=60.0)
    pidfile, hang = tmp_path / "pids", tmp_path / "hanging"
    proc = start(["-m", "icpwb.cosim.cli", "identify", str(scenario), "--runs", str(tmp_path / "runs")],
                 tmp_path, FAULTY_FMU_PIDFILE=str(pidfile), FAULTY_FMU_HANGFILE=str(hang))
    try:
        assert wait_until(hang.exists, 60), proc.stderr.read() if proc.poll() is not None else ""
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
        assert err.strip().splitlines()[-1] == (
            "icpwb: error: stuck: interrupted: terminated by SIGTERM; the run did not stop within "
            "5 s (Crashy in doStep) and was killed at t=0.50 s")
        run = tmp_path / "runs" / "stuck"
        assert run_status(run / "run.h5") == "interrupted"
        assert strict_json(run / "summary.json")["supervisor"]["ended_by"] == "stop"
        assert not any(alive(p) for p in pids_in(pidfile))
    finally:
        proc.kill()
        kill_all(pids_in(pidfile))
