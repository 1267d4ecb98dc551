"""A terminal's Ctrl-C or hang-up, or a SIGTERM, sent to the whole process group of
`icpwb batch` or `icpwb run` (the CLI started from a shell, in its own session): exit
130, every run ends `interrupted`, `cancelled` or `complete` (its file saying the same),
and at the moment the CLI has exited no process it started is left, alive or defunct:
not its forkserver, not multiprocessing's resource tracker, not a run.

The CLI is left unreaped (waitid WNOWAIT) while the process table is read: a helper that
outlived it would show there, re-parented to init, alive or defunct."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from icpwb.cosim.results.recorder import open_run, run_status
from fault_fmus import kill_all, proc_stat, processes_with_env, wait_until
from test_faults import PACED
from wbtest_scenarios import write

TESTS = Path(__file__).parent
SHORT = PACED.replace("pace_s: 0.05", "pace_s: 0.0")  # ends by itself within seconds


def session_left(leader: int) -> list[str]:
    """Every process but `leader` in its session or process group, any state (a zombie
    keeps both), as 'pid state ppid=... comm cmdline'."""
    left = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != leader:
            p = proc_stat(entry.name)
            if p is not None and leader in (p["sid"], p["pgrp"]):
                left.append(f"{p['pid']} {p['state']} ppid={p['ppid']} {p['comm']} {p['cmd'][:100]}")
    return left


def session_has(leader: int, needle: str) -> bool:
    return any(needle in line for line in session_left(leader))


def wait_exited_unreaped(pid: int, timeout: float) -> bool:
    """Until our child `pid` has exited, leaving it a zombie (its pid and session stay)."""
    return wait_until(lambda: os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
                      is not None, timeout, interval=0.01)


def samples(h5: Path) -> int:
    try:
        with open_run(h5) as f:
            return f["traces/time"].shape[0]
    except Exception:
        return 0


def ran(out: Path, name: str) -> str | None:
    """A run's status as its summary.json says it; None: it has no summary. Its run
    file, when it has one, must say the same."""
    summary = out / name / "summary.json"
    if not summary.exists():
        return None
    status = json.loads(summary.read_text())["status"]
    h5 = out / name / "run.h5"
    if h5.exists():
        assert run_status(h5) == status, f"{name}: summary {status}, file {run_status(h5)}"
    return status


CASES = {
    # name: (command, jobs, signal, when)
    "batch-jobs2-ctrl-c-while-both-step": ("batch", 2, signal.SIGINT, "stepping"),
    "batch-jobs2-hang-up-while-both-step": ("batch", 2, signal.SIGHUP, "stepping"),
    "batch-jobs1-sigterm-while-the-forkserver-preloads": ("batch", 1, signal.SIGTERM, "preloading"),
    "batch-jobs1-ctrl-c-as-the-second-run-starts": ("batch", 1, signal.SIGINT, "second"),
    "run-sigterm-while-stepping": ("run", 1, signal.SIGTERM, "stepping"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_signal_to_the_process_group_leaves_no_process(fmu_dir, tmp_path, case):
    command, jobs, sig, when = CASES[case]
    out = tmp_path / "out"
    if command == "batch":
        second = when == "second"
        paths = [write(SHORT if second else PACED, tmp_path / "a.yaml", duration=2.0 if second else 600.0)]
        paths += [write(PACED, tmp_path / f"{n}.yaml", duration=600.0) for n in "bcd"]
        args = ["batch", *map(str, paths), "--jobs", str(jobs), "--out", str(out)]
    else:
        paths = [write(PACED, tmp_path / "a.yaml", duration=600.0)]
        args = ["run", str(paths[0]), "--out", str(out)]
    marker = f"icpwb-test-{uuid.uuid4().hex}"
    env = dict(os.environ, ICPWB_TEST_MARKER=marker,
               PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    with open(tmp_path / "stdout", "w") as stdout, open(tmp_path / "stderr", "w") as stderr:
        proc = subprocess.Popen([sys.executable, "-m", "icpwb.cosim.cli", *args], cwd=tmp_path,
                                env=env, stdout=stdout, stderr=stderr, start_new_session=True)
    try:
        if when == "stepping":  # paced from 6 s on: the runs cannot end first
            ready = lambda: all(samples(out / p.stem / "run.h5") >= 5000 for p in paths[:jobs])
        elif when == "preloading":  # the server is up, no run forked from it yet
            ready = lambda: session_has(proc.pid, "multiprocessing.forkserver")
        else:  # the first run has ended, the second is being started
            ready = lambda: (out / "a" / "summary.json").exists()
        assert wait_until(ready, 120, interval=0.01), (tmp_path / "stderr").read_text()
        os.killpg(proc.pid, sig)  # as a terminal's Ctrl-C does: to every process of the group
        assert wait_exited_unreaped(proc.pid, 60), (tmp_path / "stderr").read_text()
        assert session_left(proc.pid) == []
        assert proc.wait(5) == 130, (tmp_path / "stderr").read_text()
        assert wait_until(lambda: not processes_with_env(marker), 5), processes_with_env(marker)

        statuses = {p.stem: ran(out, p.stem) for p in paths}
        if when != "second":  # there the second run may be cancelled before it started
            assert statuses["a"] == "interrupted", statuses
        if command == "batch":
            rows = {r["label"]: r["status"] for r in json.loads((out / "batch.json").read_text())["runs"]}
            assert set(rows) == set(statuses)
            for name, status in statuses.items():
                assert rows[name] == (status or "cancelled")  # no summary: never started
        assert set(statuses.values()) <= {"interrupted", "complete", None}, statuses
        if when == "second":
            assert statuses["a"] == "complete"
        if when == "stepping":  # each stopped cleanly, closing its own file, none killed
            reason = "interrupted by Ctrl-C" if sig == signal.SIGINT else f"terminated by {sig.name}"
            for p in paths[:jobs]:
                summary = json.loads((out / p.stem / "summary.json").read_text())
                assert summary["status"] == "interrupted" and summary["error"] == reason, summary["error"]
        assert "Traceback" not in (tmp_path / "stderr").read_text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        kill_all(processes_with_env(marker))


def test_a_killed_forkserver_lets_its_run_stop_and_close_its_file(fmu_dir, tmp_path):
    """The server SIGKILLed under a stepping run (the OOM killer, a stray `kill -9`): the
    run gets its death signal and closes its file itself; multiprocessing's exit code
    255 (given at once when the server dies) is not taken for the run's end."""
    path = write(PACED, tmp_path / "a.yaml", duration=600.0)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "icpwb.cosim.cli", "run", str(path), "--out",
                             str(tmp_path / "out")], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    h5 = tmp_path / "out" / "a" / "run.h5"
    try:
        assert wait_until(lambda: samples(h5) >= 5000, 120, interval=0.05)
        (server,) = [int(line.split()[0]) for line in session_left(proc.pid)
                     if f"ppid={proc.pid} " in line and "multiprocessing.forkserver" in line]
        os.kill(server, signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
        summary = json.loads((h5.parent / "summary.json").read_text())
        assert (summary["status"], run_status(h5)) == ("interrupted", "interrupted"), err
        assert summary["error"] == "its forkserver died (SIGTERM from the kernel): stopped at once"
        assert "supervisor" not in summary  # the run's own record, not a post-mortem
        assert "255" not in err and proc.returncode == 130, err
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
