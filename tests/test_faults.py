"""Faults a run must survive: a clear one-line error, a status in the file, data kept."""
from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from icpwb.cosim.results.recorder import open_run, run_info, run_status
from icpwb.cosim.run.runner import RunFailed, run_scenario
from fault_fmus import kill_tree, process_tree
from wbtest_scenarios import PARKED, scenario, write

TESTS = Path(__file__).parent


def cli(args, tmp_path, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen([sys.executable, "-m", "icpwb.cosim.cli", *args], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def summary_of(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def wait_for_samples(h5: Path, n: int, timeout: float = 60.0) -> int:
    """Read the growing file while it is written (SWMR) until it has n samples."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if h5.exists():
            try:
                with open_run(h5) as f:
                    size = f["traces/time"].shape[0]
                if size >= n:
                    return size
            except (OSError, KeyError):
                pass
        time.sleep(0.05)
    raise AssertionError(f"{h5} never reached {n} samples")


FAULTY_BALLOON = PARKED.replace(
    "Balloon: {{path: builtin:Balloon}}",
    "Balloon: {{path: builtin:Balloon, parameters: {{k_collapse: 1.0e7}}}}").replace(
    "  inputs: {{Balloon.position: 0.63}}\n", "").replace(
    "class: wbtest_controllers:Echo",
    "class: wbtest_controllers:Ramp\n  options: {{rate_mm_s: -1.0, start_mm: 1.5}}")


def test_fmu_failing_mid_run(fmu_dir, tmp_path):
    """Retracting the piston collapses a balloon made absurdly stiff: RK4 diverges at ~0.85 s."""
    with pytest.raises(RunFailed) as info:
        run_scenario(scenario(FAULTY_BALLOON, tmp_path, name="fmufail", duration=3.0), tmp_path)
    msg = str(info.value)
    assert "Balloon: doStep at t=0.85" in msg and "state 'volume' became non-finite" in msg
    assert "\n" not in msg
    run = tmp_path / "fmufail"
    assert run_status(run / "run.h5") == "failed" and summary_of(run)["status"] == "failed"
    with open_run(run / "run.h5") as f:
        assert run_info(f)["status"] == "failed" and "non-finite" in run_info(f)["error"]
        t = f["traces/time"][:]
        assert 0.8 < t[-1] < 0.9 and np.all(np.isfinite(f["traces/Balloon.volume"][:]))


def test_controller_raising(fmu_dir, tmp_path):
    text = PARKED.replace("class: wbtest_controllers:Echo", "class: wbtest_controllers:Raising") \
        .replace("  inputs: {{Balloon.position: 0.63}}\n", "")
    text = text.replace("    Balloon: {{path: builtin:Balloon}}\n",
                        "    Motor: {{path: builtin:Motor}}\n    Balloon: {{path: builtin:Balloon}}\n")
    text = text.replace("    - Phantom.icp -> Balloon.icp\n", "    - Phantom.icp -> Balloon.icp\n"
                        "    - Motor.position -> Balloon.position\n    - Balloon.load_force -> Motor.load_force\n")
    with pytest.raises(RunFailed, match=r"controller raised at t=0\.5 s: RuntimeError: boom"):
        run_scenario(scenario(text, tmp_path, name="ctlfail"), tmp_path)
    with open_run(tmp_path / "ctlfail" / "run.h5") as f:
        assert run_info(f)["status"] == "failed"
        assert f["controller/time"][-1] == pytest.approx(0.49)  # ticks before the raise kept


# A run that cannot end before the test's signal, whatever the machine's load: fast up to
# 6 s (simulated), then 50 ms of wall time a tick (the 600 s would take 50 minutes).
PACED = PARKED.replace("class: wbtest_controllers:Echo",
                       "class: wbtest_controllers:Echo\n  options: {{pace_s: 0.05, pace_after_s: 6.0}}")


@pytest.mark.parametrize("sig, status, code", [(signal.SIGINT, "interrupted", 130),
                                               (signal.SIGTERM, "interrupted", 130)])
def test_ctrl_c_and_sigterm(fmu_dir, tmp_path, sig, status, code):
    path = write(PACED, tmp_path / "long.yaml", duration=600.0)
    proc = cli(["run", str(path), "--out", str(tmp_path / "out")], tmp_path)
    h5 = tmp_path / "out" / "long" / "run.h5"
    wait_for_samples(h5, 3000)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert f"long: {status}" in err and len(err.strip().splitlines()) == 1
    assert summary_of(h5.parent)["status"] == status
    with open_run(h5) as f:
        assert run_info(f)["status"] == status
        n = f["traces/time"].shape[0]
        assert n > 3000 and np.all(np.diff(f["traces/time"][:]) > 0)


def test_sigkill_loses_at_most_the_last_second(fmu_dir, tmp_path):
    """The run's writer SIGKILLed (its supervisor too): the file keeps all but the last block."""
    path = write(PACED, tmp_path / "killed.yaml", duration=600.0)
    proc = cli(["run", str(path), "--out", str(tmp_path / "out")], tmp_path)
    h5 = tmp_path / "out" / "killed" / "run.h5"
    wait_for_samples(h5, 5000)
    assert len(process_tree(proc.pid)) >= 2  # the run steps in a child of the CLI
    kill_tree(proc.pid)
    proc.wait(timeout=30)
    time.sleep(0.2)
    # What the reader saw last before the kill is at most one flush block (1 s) behind.
    with open_run(h5) as f:
        assert f["status"][0] == b"running" and run_info(f)["status"] == "running"
        t = f["traces/time"][:]
        icp = f["traces/Phantom.icp"][:]
    # Channels are separate datasets: a kill between two of them leaves them one block apart.
    n = min(t.size, icp.size)
    assert n >= 5000 and abs(t.size - icp.size) <= 1000 and n % 1000 == 0
    assert np.all(np.isfinite(icp[:n])) and np.all(np.diff(t[:n]) > 0) and run_status(h5) == "running"
    assert not (h5.parent / "summary.json").exists()


def test_full_output_disk(fmu_dir, tmp_path):
    """The run file may not grow past 600 kB (RLIMIT_FSIZE, `ulimit -f`): stopped before a
    block fails to write, like a full disk, and reported as the file-size limit it is."""
    path = write(PARKED, tmp_path / "full.yaml", duration=120.0)

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes fail with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (600_000, 600_000))

    proc = cli(["run", str(path), "--out", str(tmp_path / "out")], tmp_path, preexec_fn=limit)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert "full: failed: output: the file-size limit (ulimit -f: 600 kB) is reached" in err
    assert "the disk is not full" in err and len(err.strip().splitlines()) == 1
    run = tmp_path / "out" / "full"
    assert summary_of(run)["status"] == "failed"
    with open_run(run / "run.h5") as f:  # everything written before the fault reads back
        assert run_info(f)["status"] == "failed" and "file-size limit" in run_info(f)["error"]
        t = f["traces/time"][:]
        assert t.size > 2000 and np.all(np.diff(t) > 0)
        assert f["traces/Phantom.icp"].shape == t.shape


@pytest.fixture
def bad_fmus(fmu_dir, tmp_path):
    corrupt = tmp_path / "Corrupt.fmu"
    corrupt.write_bytes((fmu_dir / "Phantom.fmu").read_bytes()[:2000])
    me_only = tmp_path / "MEonly.fmu"
    with zipfile.ZipFile(fmu_dir / "Phantom.fmu") as src, zipfile.ZipFile(me_only, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"<CoSimulation ", b"<ModelExchange ")
            dst.writestr(item, data)
    return {"corrupt": corrupt, "me": me_only, "missing": tmp_path / "Nowhere.fmu"}


@pytest.mark.parametrize("kind, message", [
    ("corrupt", r"Corrupt\.fmu: not an FMU \(the file is not a zip archive\)"),
    ("me", r"MEonly\.fmu: the FMU offers no Co-Simulation interface"),
    ("missing", r"no such FMU file \S*Nowhere\.fmu$"),
])
def test_bad_fmu_files(bad_fmus, tmp_path, kind, message):
    path = write(PARKED.replace("builtin:Phantom", str(bad_fmus[kind])), tmp_path / f"{kind}.yaml")
    proc = cli(["run", str(path), "--out", str(tmp_path / "out")], tmp_path)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2  # refused before the run: a configuration error
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"icpwb: error: {kind}.yaml: plant.fmus.Phantom")
    import re
    assert re.search(message, lines[0]), lines[0]
    assert not (tmp_path / "out").exists()


def test_bad_scenario_is_one_line_and_nonzero(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("name: typo\nduration: 1\nplant:\n  fmus:\n    A: {path: x.fmu}\n  conections: []\n")
    proc = cli(["run", str(path)], tmp_path)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2  # a configuration error
    assert err.strip() == "icpwb: error: typo.yaml: plant.conections: unknown key"
