"""Readers never change outcomes: SWMR readers held across a run's end, and truncated or
foreign files refused in one line, within seconds, by `open_run` and the scripts."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from icpwb.cosim.results import recorder
from icpwb.cosim.results.recorder import open_run, run_info, run_status
from icpwb.cosim.run.runner import run_scenario
from fault_fmus import first_line, freeze, thaw
from test_faults import wait_for_samples
from wbtest_scenarios import PARKED, scenario, write

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).parent
sys.path.insert(0, str(ROOT / "scripts"))
import _runfile  # noqa: E402  (the scripts' standalone copy of the checks)

ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(TESTS), os.environ.get("PYTHONPATH", "")]))

READER = r"""
import json, sys, time
from icpwb.cosim.results.recorder import open_run, run_info
while True:  # until the writer is in SWMR mode and has written a few blocks
    try:
        f = open_run(sys.argv[1])
        if f["traces/time"].shape[0] >= 2000:
            break
        f.close()
    except (OSError, KeyError, ValueError):
        pass
    time.sleep(0.02)
print(run_info(f)["status"], flush=True)
sys.stdin.readline()  # held open until the test says the run has ended
for name in ("beats/start_s", "traces/time"):
    f[name].refresh()
info = run_info(f)
print(json.dumps({"status": info["status"], "wall_time_s": info.get("wall_time_s"),
                  "beats": f["beats/start_s"].shape[0], "samples": f["traces/time"].shape[0]}))
"""


def test_readers_held_across_the_end_of_a_run(fmu_dir, tmp_path):
    """Two reader processes hold the file (SWMR) while `icpwb run` finishes it."""
    path = write(PARKED, tmp_path / "watched.yaml", duration=8.0)
    # Paced, 2 ms a tick: the run lasts seconds, not the compiled loop's tenth of one.
    path.write_text(path.read_text().replace("class: wbtest_controllers:Echo",
                                             "class: wbtest_controllers:Echo\n  options: {pace_s: 0.002}"))
    h5 = tmp_path / "out" / "watched" / "run.h5"
    run = subprocess.Popen([sys.executable, "-m", "icpwb.cosim.cli", "run", str(path), "--out",
                            str(tmp_path / "out")], cwd=tmp_path, env=ENV,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    readers = [subprocess.Popen([sys.executable, "-c", READER, str(h5)], env=ENV, text=True,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE) for _ in range(2)]
    frozen: list[int] = []
    try:
        # The run frozen once it has the samples the readers wait for: it cannot end before
        # both hold the file, however long their interpreters take to start.
        wait_for_samples(h5, 2000, timeout=120)
        frozen = freeze(run.pid)
        for r in readers:  # both hold the file before the run ends
            assert first_line(r.stdout, 120).strip() == "running"
        thaw(frozen)
        out, err = run.communicate(timeout=120)
        assert run.returncode == 0, err
        summary = json.loads((h5.parent / "summary.json").read_text())
        assert summary["status"] == "complete" and "summary_error" not in summary, summary
        with open_run(h5) as f:  # a new reader while the others still hold it
            info = run_info(f)
            assert info["status"] == "complete" and info["error"] is None
            assert info["wall_time_s"] > 0 and info["finished"] >= info["started"]
            n_beats, n_samples = f["beats/start_s"].shape[0], f["traces/time"].shape[0]
        assert n_beats >= 5 and n_samples == 8001
        for r in readers:
            seen = json.loads(r.communicate("\n", timeout=60)[0])
            assert seen == {"status": "complete", "wall_time_s": info["wall_time_s"],
                            "beats": n_beats, "samples": n_samples}
            assert r.returncode == 0
    finally:
        thaw(frozen)
        for p in [run, *readers]:
            if p.poll() is None:
                p.kill()
                p.wait()


def test_recorder_close_with_readers_holding_the_file(tmp_path):
    """Recorder.close alone: it never reopens the file, so a reader's lock cannot fail it."""
    h5 = tmp_path / "run.h5"
    rec = recorder.Recorder(h5, {"seed": 1})
    traces = rec.stream("traces", [("time", "s")], block_rows=1000)
    beats = rec.table("beats", [("start_s", "s"), ("mean", "mmHg"), ("amp", "mmHg")])
    rec.start()
    for k in range(3000):
        traces.row()[0] = k * 1e-3
        if traces.commit():
            traces.write()
    readers = [subprocess.Popen([sys.executable, "-c", READER, str(h5)], env=ENV, text=True,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE) for _ in range(3)]
    try:
        for r in readers:
            assert first_line(r.stdout, 120).strip() == "running"
        beats.extend(np.column_stack([np.arange(7.0), np.full(7, 15.0), np.ones(7)]))
        rec.close("complete", None, {"wall_time_s": 2.5})
        assert rec.partial_error is None and not rec.broken
        for r in readers:
            seen = json.loads(r.communicate("\n", timeout=60)[0])
            assert seen == {"status": "complete", "wall_time_s": 2.5, "beats": 7, "samples": 3000}
    finally:
        for r in readers:
            if r.poll() is None:
                r.kill()
                r.wait()
    assert run_status(h5) == "complete"


# ---------------------------------------------------------------- truncated and foreign
@pytest.fixture(scope="module")
def real_run(fmu_dir, tmp_path_factory) -> Path:
    """A complete run file of a real (3 s) run."""
    out = tmp_path_factory.mktemp("readers")
    summary = run_scenario(scenario(PARKED, out, name="real", duration=3.0), out)
    assert summary["status"] == "complete"
    return Path(summary["run_file"])


def killed_copy(src: Path, dst: Path) -> Path:
    """A copy of `src` whose SWMR writer was SIGKILLed (its consistency flags stay set)."""
    shutil.copy(src, dst)
    writer = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time, h5py\n"
         "f = h5py.File(sys.argv[1], 'r+', libver='latest'); f.swmr_mode = True\n"
         "f['status'][0] = b'running'; f.flush(); print('ready', flush=True); time.sleep(60)\n",
         str(dst)], stdout=subprocess.PIPE, text=True)
    try:
        assert first_line(writer.stdout, 120).strip() == "ready"
    finally:
        os.kill(writer.pid, signal.SIGKILL)
        writer.wait()
    return dst


def cut(src: Path, dst: Path, fraction: float) -> tuple[Path, int, int]:
    data = src.read_bytes()
    n = int(len(data) * fraction)
    dst.write_bytes(data[:n])
    return dst, n, len(data)


OPENERS = {"icpwb.cosim.results.recorder": recorder.open_run, "scripts/_runfile": _runfile.open_run}


def refused(opener, path: Path, match: str) -> float:
    """Seconds `opener` took to refuse `path` with RunFileError matching `match`."""
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=match) as info:
        opener(path).close()
    assert type(info.value).__name__ == "RunFileError" and "\n" not in str(info.value)
    return time.perf_counter() - t0


@pytest.mark.parametrize("which", OPENERS)
@pytest.mark.parametrize("killed", [False, True], ids=["closed", "killed"])
def test_truncated_file_is_refused_fast(real_run, tmp_path, which, killed):
    src = killed_copy(real_run, tmp_path / "killed.h5") if killed else real_run
    if killed:
        with OPENERS[which](src) as f:  # the killed file itself is fine
            assert f["status"][0] == b"running"
    for fraction in (0.003, 0.3, 0.9, 0.999):
        path, n, total = cut(src, tmp_path / "cut.h5", fraction)
        took = refused(OPENERS[which], path, rf"^{path}: truncated run file \({n} of {total} bytes\)$")
        assert took < 5.0, f"{fraction}: {took:.2f} s"
    assert run_status(path) == "unreadable"


def test_report_and_scripts_name_a_truncated_file_in_one_line(real_run, tmp_path):
    path, n, total = cut(real_run, tmp_path / "cut.h5", 0.5)
    expected = f"{path}: truncated run file ({n} of {total} bytes)"
    commands = [[sys.executable, "-m", "icpwb.cosim.cli", "report", str(path), "--out", str(tmp_path / "r")],
                [sys.executable, str(ROOT / "scripts" / "beat_table.py"), str(path)],
                [sys.executable, str(ROOT / "scripts" / "plot_traces.py"), str(path)],
                [sys.executable, str(ROOT / "scripts" / "compare_runs.py"), str(real_run), str(path)]]
    for cmd in commands:
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=tmp_path, env=ENV)
        took = time.perf_counter() - t0
        assert proc.returncode != 0 and proc.stderr.count("\n") == 1, (cmd, proc.stderr)
        assert proc.stderr.strip().endswith(expected), (cmd, proc.stderr)
        assert took < 30.0, (cmd, took)  # interpreter and matplotlib start-up included


def foreign_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, what the error must say)."""
    files = {}
    with h5py.File(tmp_path / "other.h5", "w") as f:  # someone else's HDF5 file
        f["data"] = np.arange(10.0)
    files["other HDF5"] = (tmp_path / "other.h5", r"not a workbench run file \(no /traces/time, /status")
    with h5py.File(tmp_path / "bare.h5", "w") as f:  # traces, but not written by a Recorder
        f["traces/time"] = np.zeros(3)
    files["bare traces"] = (tmp_path / "bare.h5", r"not a workbench run file \(no /status")
    (tmp_path / "notes.txt").write_text("scenario: plant_only\n" * 100)
    files["text"] = (tmp_path / "notes.txt", r"not a workbench run file \(not HDF5\)")
    (tmp_path / "image.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 40)
    files["png"] = (tmp_path / "image.png", r"not a workbench run file \(not HDF5\)")
    return files


@pytest.mark.parametrize("which", OPENERS)
def test_foreign_files_are_refused(real_run, tmp_path, which):
    for name, (path, match) in foreign_files(tmp_path).items():
        assert refused(OPENERS[which], path, rf"^{path}: {match}") < 5.0, name
        assert run_status(path) == "unreadable"
    (tmp_path / "empty.h5").write_bytes(b"")  # what a run file is while it is created
    with pytest.raises(OSError, match=f"^{tmp_path / 'empty.h5'}: empty file"):
        OPENERS[which](tmp_path / "empty.h5")
    with OPENERS[which](real_run) as f:  # and the real one is not
        assert f["traces/time"].shape[0] == 3001


def test_report_names_a_foreign_file_in_one_line(real_run, tmp_path):
    path, _ = foreign_files(tmp_path)["other HDF5"]
    proc = subprocess.run([sys.executable, "-m", "icpwb.cosim.cli", "report", str(path)], capture_output=True,
                          text=True, timeout=60, cwd=tmp_path, env=ENV)
    assert proc.returncode != 0 and proc.stderr.count("\n") == 1
    assert f"{path}: not a workbench run file (no /traces/time" in proc.stderr
