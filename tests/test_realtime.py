"""Real-time pacing (plant.pacing: realtime, icpwb run --realtime) and `icpwb watch`.

The pacer's deadlines are checked on a fake clock against lateness computed by hand;
paced runs of the real three-FMU plant through both steppers check that the run is not
faster than real time, that pacing leaves the traces bit for bit as they are, and that
the summary's lateness is that of the /pacing stream. A too-slow controller over a
lateness limit fails the run with the file kept. `icpwb watch --once` is checked on a
finished, a failed and a running file (a child process writing it)."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from icpwb.cosim.cli import main
from icpwb.cosim.results.recorder import run_info
from icpwb.cosim.results.watch import Frame, read_frame, title_of, watch
from icpwb.cosim.run.runner import RunFailed, run_scenario, with_overrides
from icpwb.cosim.step.pacing import LateTick, Pacer
from fault_fmus import freeze, thaw
from test_faults import wait_for_samples
from wbtest_controllers import Hold
from wbtest_scenarios import THREE_FMU, scenario, write

ICPWB = Path(sys.executable).with_name("icpwb")


def _env() -> dict:
    """The child's environment: the session's FMU folder (set by the fmu_dir fixture) and
    the tests' folder for wbtest_controllers."""
    return os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parent)}


class FakeClock:
    """A monotonic ns clock that moves only when told, or by a sleep (which wakes
    `wake_ns` after the time asked for, as a real sleep does)."""

    def __init__(self, wake_ns: int = 50_000):
        self.now, self.wake_ns, self.slept = 0, wake_ns, []

    def __call__(self) -> int:
        return self.now

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.now += int(round(s * 1e9)) + self.wake_ns

    def work(self, ms: float) -> None:
        self.now += int(round(ms * 1e6))


def test_deadlines_count_from_the_start_so_a_late_tick_is_caught_up():
    clock = FakeClock()
    seen = []
    pacer = Pacer(0.010, 10, None, lambda t, late, over: seen.append((t, late, over)),
                  clock=clock, sleep=clock.sleep)
    work_ms = [3, 3, 25, 3, 3, 3, 3]  # period 2 runs 15 ms past the next deadline
    for i, w in enumerate(work_ms):
        pacer.wait(10 * i, 0.001)
        for k in range(10 * i + 1, 10 * i + 10):
            pacer.wait(k, 0.001)  # no tick due: no wait, nothing recorded
        clock.work(w)
    # by hand: tick 0 starts the clock at 0; ticks 1, 2 sleep from 3 ms to their
    # deadlines 10, 20 ms and wake 50 us late; tick 2's work ends at 45.05 ms, so tick 3
    # (deadline 30) is 15.05 ms late, tick 4 (40) 8.05, tick 5 (50) 1.05; tick 6 (60) is
    # reached at 54.05 ms and sleeps: deadlines did not move.
    assert [late for _, late, _ in seen] == pytest.approx([0, 50, 50, 15050, 8050, 1050, 50])
    assert [over for _, _, over in seen] == [False, False, False, True, True, True, False]
    assert [t for t, _, _ in seen] == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
    assert clock.slept == pytest.approx([0.007, 0.00695, 0.00595])
    pacer.finish(70)  # at 63.05 ms: waits for 70 ms (+ the wake-up)
    assert clock.slept[-1] == pytest.approx(0.00695)
    s = pacer.summary()
    assert s["n"] == 7 and s["overruns"] == 3 and s["max"] == pytest.approx(15050)
    assert s["p50"] == pytest.approx(50)
    assert s["paced_wall_s"] == pytest.approx(0.07005)


def test_a_tick_later_than_the_limit_raises_with_the_numbers():
    clock = FakeClock(wake_ns=0)
    pacer = Pacer(0.010, 10, 10.0, clock=clock, sleep=clock.sleep)
    pacer.wait(0, 0.001)
    clock.work(20.5)  # tick 1 (deadline 10 ms) starts at 20.5 ms: 10.5 ms late
    with pytest.raises(LateTick) as err:
        pacer.wait(10, 0.001)
    assert str(err.value) == ("real-time pacing: the tick at t=0.01 s started 10.500 ms after "
                              "its deadline, over plant.max_lateness_ms 10 ms")


def _traces(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {k: f["traces"][k][:] for k in f["traces"]}


@pytest.mark.parametrize("loop", ["python", "compiled"])
def test_a_paced_run_is_not_faster_than_real_time_and_steps_the_same(fmu_dir, tmp_path, loop):
    base = with_overrides(scenario(THREE_FMU, tmp_path, name="fast", duration=0.5),
                          {"plant.master": loop})
    fast = run_scenario(base, tmp_path)
    paced = with_overrides(base, {"name": "paced", "plant.pacing": "realtime"})
    t0 = time.monotonic()
    s = run_scenario(paced, tmp_path)
    wall = time.monotonic() - t0
    assert s["status"] == "complete" and s["master_loop"] == loop == fast["master_loop"]
    assert wall >= 0.5 and s["wall_time_s"] >= 0.5 and s["pacing"]["paced_wall_s"] >= 0.5
    assert s["pacing"]["mode"] == "realtime" and s["pacing"]["period_s"] == 0.01
    late = s["controller"]["lateness_us"]
    assert set(late) == {"p50", "p99", "max", "n", "overruns"} and late["n"] == 50
    assert s["controller"]["ticks"] == 50  # the controller's own block is kept beside it
    with h5py.File(s["run_file"], "r") as f:
        np.testing.assert_allclose(f["pacing/time"][:], np.arange(50) * 0.01, atol=1e-12)
        lat = f["pacing/lateness_us"][:]
        over = f["pacing/overrun"][:]
    assert np.all(lat >= 0) and lat[0] == 0.0
    assert late["p50"] == pytest.approx(np.percentile(lat, 50))
    assert late["p99"] == pytest.approx(np.percentile(lat, 99))
    assert late["max"] == pytest.approx(lat.max()) and late["overruns"] == int(over.sum())
    a, b = _traces(fast["run_file"]), _traces(s["run_file"])
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_ticks_over_the_lateness_limit_fail_the_run_and_keep_the_file(fmu_dir, tmp_path):
    slow = THREE_FMU.replace("wbtest_controllers:Hold", "wbtest_controllers:Slow")  # 15 ms a tick
    loaded = with_overrides(scenario(slow, tmp_path, name="late", duration=2.0),
                            {"plant.pacing": "realtime", "plant.max_lateness_ms": 20})
    with pytest.raises(RunFailed) as err:
        run_scenario(loaded, tmp_path)
    s = err.value.summary
    assert s["status"] == "failed"
    assert s["error"].startswith("real-time pacing: the tick at t=")
    assert s["error"].endswith("ms after its deadline, over plant.max_lateness_ms 20 ms")
    late = s["controller"]["lateness_us"]
    # each tick starts >= 15 ms after the one before, 10 ms after its deadline: >= 5 ms
    # later, so tick k is >= 5k ms late and the limit falls at tick 5 at the latest (a
    # loaded machine reaches it sooner)
    assert late["max"] > 20_000 and 2 <= late["n"] <= 6
    assert late["overruns"] == late["n"] - 1  # every tick after the first arrives late
    saved = json.loads((tmp_path / "late" / "summary.json").read_text())
    assert saved["error"] == s["error"]
    with h5py.File(s["run_file"], "r") as f:
        info = run_info(f)
        assert info["status"] == "failed" and info["error"] == s["error"]
        assert len(f["traces/time"]) >= 10 * (late["n"] - 1)  # the steps before the late tick
        lat = f["pacing/lateness_us"][:]
    assert lat.size == late["n"] and lat[0] == 0.0 and np.all(np.diff(lat) >= 5_000)
    assert np.all(lat[:-1] <= 20_000) and lat[-1] > 20_000  # failed at the first tick over it
    frame = _watch_once(Path(s["run_file"]), tmp_path / "late.png")
    assert frame.status == "failed" and s["error"] in title_of(frame)


class Tracking(Hold):
    """Hold, naming its logged target as the position's reference (as the tracking
    controllers do)."""

    references = {"position": "reference_mm"}


def _watch_once(h5: Path, png: Path, window: str = "10"):
    assert main(["watch", str(h5), "--once", "--out", str(png), "--window", window]) == 0
    with open(png, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    with h5py.File(h5, "r", swmr=True) as f:
        return read_frame(f, float(window) or None)


def test_watch_once_on_a_finished_file_shows_its_traces_and_reference(fmu_dir, tmp_path, capsys):
    s = run_scenario(scenario(THREE_FMU, tmp_path, name="done", duration=1.5), tmp_path,
                     controller=Tracking(target_mm=1.2))
    png = tmp_path / "snap" / "done.png"
    frame = _watch_once(Path(s["run_file"]), png, window="1")
    out = capsys.readouterr().out
    assert out.splitlines() == ["done: complete at t = 1.50 s", str(png)]
    import matplotlib.image

    assert matplotlib.image.imread(png).shape[0] > 300
    assert frame.status == "complete" and frame.t_end == pytest.approx(1.5)
    with h5py.File(s["run_file"], "r") as f:
        t, icp = f["traces/time"][:], f["traces/Phantom.icp"][:]
        ref = f["controller/reference_mm"][:]
    keep = t >= 0.5 - 1e-12  # the last second
    np.testing.assert_array_equal(frame.icp[0], t[keep])
    np.testing.assert_array_equal(frame.icp[1], icp[keep])
    assert frame.reference[1].size == 100 and np.all(frame.reference[1] == 1.2)  # Hold's target
    np.testing.assert_array_equal(frame.reference[1], ref[-100:])  # the file's last second
    assert frame.icp_unit == "mmHg" and frame.position_unit == "mm"


def test_watch_follows_a_file_a_child_process_is_writing(fmu_dir, tmp_path):
    path = write(THREE_FMU, tmp_path / "live.yaml", duration=30.0)
    child = subprocess.Popen([str(ICPWB), "-q", "run", str(path), "--realtime", "--duration", "5",
                              "--out", str(tmp_path / "runs")], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env=_env())
    h5 = tmp_path / "runs" / "live" / "run.h5"
    frozen: list[int] = []
    try:
        wait_for_samples(h5, 1, timeout=240)
        # Frozen while the snapshot is drawn (seconds on a loaded machine): the run cannot
        # end before it is seen running, and thawed at the live loop's first refresh.
        frozen = freeze(child.pid)
        frame = _watch_once(h5, tmp_path / "live.png")
        assert frame.status == "running", child.stderr.read() if child.poll() else ""
        assert 0 < frame.t_end < 5.0 and frame.icp is not None and frame.icp[1].size > 0
        # the live loop: one open SWMR handle, refreshed until the run ends
        lines: list[str] = []

        def said(line: str) -> None:
            lines.append(line)
            thaw(frozen)

        last = watch(h5, tmp_path / "follow.png", window_s=None, refresh_s=0.5, say=said)
        assert last.status == "complete" and last.t_end == pytest.approx(5.0)
        reached = [float(re.search(r"at t = ([\d.]+) s", ln).group(1)) for ln in lines]
        assert len(reached) >= 2 and reached == sorted(reached) and reached[0] < 5.0 == reached[-1]
        assert lines[-1].startswith("live: complete at t = 5.00 s")
        assert child.wait(timeout=240) == 0, child.stderr.read()
    finally:
        thaw(frozen)
        if child.poll() is None:
            child.kill()
            child.wait()
    frame = _watch_once(h5, tmp_path / "end.png", window="0")
    assert frame.status == "complete" and frame.t_end == pytest.approx(5.0)
    assert frame.icp[0].size == 5001 and frame.lateness_us["n"] == 500
    summary = json.loads((h5.parent / "summary.json").read_text())
    assert summary["controller"]["lateness_us"]["max"] == pytest.approx(frame.lateness_us["max"])


def test_watch_errors_are_one_line(tmp_path, capsys):
    assert main(["watch", str(tmp_path / "none.h5"), "--once", "--out", str(tmp_path / "a.png")]) == 1
    assert capsys.readouterr().err.splitlines() == [f"icpwb: error: {tmp_path / 'none.h5'}: no such run file"]
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = [1.0]
    assert main(["watch", str(tmp_path / "other.h5"), "--once", "--out", str(tmp_path / "a.png")]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"icpwb: error: {tmp_path / 'other.h5'}: not a workbench run file")
    (tmp_path / "text.h5").write_text("not hdf5")
    assert main(["watch", str(tmp_path / "text.h5"), "--once", "--out", str(tmp_path / "a.png")]) == 1
    assert capsys.readouterr().err.splitlines() == [
        f"icpwb: error: {tmp_path / 'text.h5'}: not a workbench run file (not HDF5)"]
    assert main(["watch", str(tmp_path / "text.h5"), "--once"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "icpwb: error: watch: --once needs --out PNG (a snapshot is written, not shown)"]
    assert not (tmp_path / "a.png").exists()


def test_run_options_override_the_scenario(fmu_dir, tmp_path):
    path = write(THREE_FMU, tmp_path / "cli.yaml", duration=30.0)
    proc = subprocess.run([str(ICPWB), "--json", "run", str(path), "--realtime", "--duration", "0.3",
                           "--out", str(tmp_path / "runs")], capture_output=True, text=True, timeout=300,
                          env=_env())
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["sim_time_s"] == pytest.approx(0.3) and s["pacing"]["mode"] == "realtime"
    assert s["controller"]["lateness_us"]["n"] == 30 and s["pacing"]["paced_wall_s"] >= 0.3
    proc = subprocess.run([str(ICPWB), "run", str(path), "--duration", "-1"], capture_output=True,
                          text=True, timeout=300, env=_env())
    assert proc.returncode == 2
    assert proc.stderr.splitlines()[-1].startswith("icpwb: error: cli.yaml: duration")


def test_a_running_file_without_new_rows_is_flagged():
    frame = Frame(status="running", error=None, name="r", t_end=3.0, icp=None, icp_unit="",
                  position=None, position_unit="", reference=None, beats=None, lateness_us=None)
    assert title_of(frame) == "r: running at t = 3.00 s"
    frame.stalled_s = 12.4
    assert title_of(frame) == "r: running at t = 3.00 s (no new rows for 12 s: killed?)"
    frame.status = "failed"  # a finished file is not waiting for anything
    assert title_of(frame) == "r: failed at t = 3.00 s"
