"""The post-processing example scripts in scripts/, run as subprocesses on real run files."""
from __future__ import annotations

import ast
import csv
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import PLANT_ONLY, load_scenario, parse_scenario

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
NAMES = ["plot_traces.py", "beat_table.py", "compare_runs.py"]


def script(name: str, *args: object, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPTS / name), *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=cwd)


def ok(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def png(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def compare_rows(stdout: str) -> dict[int, list[str]]:
    rows = [line.split() for line in stdout.splitlines()]
    return {int(r[0]): r for r in rows if r and r[0].isdigit()}


@pytest.fixture(scope="module")
def runs(fmu_dir, tmp_path_factory) -> dict:
    """Two 6 s runs of the default scenario with the same seed, and the first one's summary."""
    loaded = load_scenario(PLANT_ONLY)
    raw = dict(loaded.raw, duration=6.0)
    files, summaries = [], []
    for k in range(2):
        out = tmp_path_factory.mktemp(f"scripts_run{k}")
        summary = run_scenario(parse_scenario(raw, "test", loaded.base_dir), out)
        assert summary["status"] == "complete"
        files.append(Path(summary["run_file"]))
        summaries.append(summary)
    assert files[0] == files[0].parent.parent / "plant_only" / "run.h5"
    return {"files": files, "summary": summaries[0]}


def test_scripts_import_nothing_from_the_project():
    allowed = {"h5py", "numpy", "matplotlib", "_runfile", "__future__"} | set(sys.stdlib_module_names)
    for path in [SCRIPTS / "_runfile.py", *(SCRIPTS / n for n in NAMES)]:
        tree = ast.parse(path.read_text())
        assert ast.get_docstring(tree), path.name
        mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        mods |= {n.module.split(".")[0] for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom) and n.module and n.level == 0}
        assert mods <= allowed, f"{path.name} imports {mods - allowed}"


def test_plot_traces(runs, tmp_path):
    run = runs["files"][0]
    out = tmp_path / "all.png"
    assert "wrote" in ok(script("plot_traces.py", run, "--out", out, cwd=tmp_path))
    png(out)
    win = tmp_path / "window.png"
    ok(script("plot_traces.py", run, "--channels", "Phantom.icp", "Phantom.ecg",
              "--t0", 1, "--t1", 3, "--out", win, cwd=tmp_path))
    png(win)
    bad = script("plot_traces.py", run, "--channels", "Phantom.nope", "--out", tmp_path / "x.png", cwd=tmp_path)
    assert bad.returncode != 0 and "Phantom.nope" in bad.stderr and "Phantom.icp" in bad.stderr
    assert not (tmp_path / "x.png").exists()


def read_csv(path: Path) -> np.ndarray:
    with open(path) as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["beat", "start_s", "mean_mmHg", "p2p_mmHg"]
    return np.array(rows[1:], dtype=float)


def test_beat_table_from_beats_group(runs, tmp_path):
    run = runs["files"][0]
    out = ok(script("beat_table.py", run, "--csv", tmp_path / "beats.csv", cwd=tmp_path))
    assert "/beats" in out.splitlines()[0]
    table = read_csv(tmp_path / "beats.csv")
    with h5py.File(run, "r") as f:
        np.testing.assert_array_equal(table[:, 1], f["beats/start_s"][:])
    assert len(table) >= 4 and list(table[:, 0]) == list(range(1, len(table) + 1))
    assert abs(table[:, 3].mean() - 1.0) < 0.1
    assert abs(table[:, 2].mean() - 15.0) < 0.3
    assert table[:, 2].mean() == pytest.approx(runs["summary"]["icp"]["beat_mean_mmHg"], abs=1e-9)
    assert f"mean over {len(table)} beats" in out


def test_beat_table_computed_from_ecg_when_beats_missing(runs, tmp_path):
    run = tmp_path / "run.h5"
    shutil.copy(runs["files"][0], run)
    with h5py.File(run, "r+") as f:
        reference = {k: f["beats"][k][:] for k in ("start_s", "mean", "p2p")}
        del f["beats"]
    out = ok(script("beat_table.py", run, "--csv", tmp_path / "beats.csv", cwd=tmp_path))
    assert "computed from Phantom.icp and Phantom.ecg" in out
    table = read_csv(tmp_path / "beats.csv")
    assert abs(table[:, 3].mean() - 1.0) < 0.1
    assert abs(table[:, 2].mean() - 15.0) < 0.3
    # the numpy R-peak detector finds the same beats as the workbench's own (scipy) one
    np.testing.assert_allclose(table[:, 1], reference["start_s"], atol=1e-12)
    np.testing.assert_allclose(table[:, 2], reference["mean"], atol=1e-9)
    np.testing.assert_allclose(table[:, 3], reference["p2p"], atol=1e-9)


def test_compare_same_scenario_and_seed_is_identical(runs, tmp_path):
    a, b = runs["files"]
    out = ok(script("compare_runs.py", a, b, "--channel", "Phantom.icp", "--out", tmp_path / "cmp.png",
                    cwd=tmp_path))
    png(tmp_path / "cmp.png")
    rows = compare_rows(out)
    assert sorted(rows) == [0, 1]
    for r in rows.values():
        assert r[1] == "complete" and r[2] == "1"
        assert float(r[3]) == pytest.approx(runs["summary"]["icp"]["mean_mmHg"], rel=1e-5)
        assert float(r[4]) == pytest.approx(runs["summary"]["icp"]["min_mmHg"], rel=1e-5)
        assert float(r[5]) == pytest.approx(runs["summary"]["icp"]["max_mmHg"], rel=1e-5)
    assert float(rows[1][6]) == 0.0


def test_compare_reports_a_difference(runs, tmp_path):
    shifted = tmp_path / "shifted.h5"
    shutil.copy(runs["files"][0], shifted)
    with h5py.File(shifted, "r+") as f:
        f["traces/Phantom.icp"][:] = f["traces/Phantom.icp"][:] + 0.25
    out = ok(script("compare_runs.py", runs["files"][0], shifted, cwd=tmp_path))
    png(tmp_path / "compare.png")  # the default output, in the working folder
    assert float(compare_rows(out)[1][6]) == pytest.approx(0.25, abs=1e-9)


def test_scripts_read_a_killed_run(runs, tmp_path):
    """A file whose SWMR writer was SIGKILLed cannot be opened in plain read mode."""
    run = tmp_path / "killed.h5"
    shutil.copy(runs["files"][0], run)
    writer = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time, h5py\n"
         "f = h5py.File(sys.argv[1], 'r+', libver='latest'); f.swmr_mode = True\n"
         "f['status'][0] = b'running'; f.flush(); print('ready', flush=True); time.sleep(60)\n",
         str(run)], stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline().strip() == "ready"
    finally:
        os.kill(writer.pid, signal.SIGKILL)
        writer.wait()
    with pytest.raises(OSError):
        h5py.File(run, "r")
    assert "/beats" in ok(script("beat_table.py", run, cwd=tmp_path))
    rows = compare_rows(ok(script("compare_runs.py", run, runs["files"][1], cwd=tmp_path)))
    assert rows[0][1] == "running" and float(rows[1][6]) == 0.0
