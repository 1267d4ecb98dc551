"""The fault suite: each class of fault of the adversarial review, tried with parts the
tests build (C FMUs, throwaway controllers, hostile files). Each must end clean: a
one-line message naming the part, the time and the cause, an exit code and a file
status that tell the truth, and nothing already written lost. docs/faults.md has a row
for each, naming its test here or where the class is tried in depth."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from icpwb.cosim.results.recorder import open_run, run_info
from icpwb.cosim.run.runner import RunFailed, run_scenario
from wbtest_scenarios import THREE_FMU, scenario, write

TESTS = Path(__file__).parent


def three_fmu(cls: str) -> str:
    return (THREE_FMU.replace("wbtest_controllers:Hold", f"wbtest_faults:{cls}")
            .replace("options: {{target_mm: 1.2}}", "options: {{}}"))


def icpwb(args: list[str], cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(TESTS)}
    return subprocess.run([sys.executable, "-m", "icpwb.cosim.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=env)


# --- controllers ------------------------------------------------------------------------
def test_a_controller_raising_keyboard_interrupt_is_a_controller_error_not_ctrl_c(fmu_dir, tmp_path):
    with pytest.raises(RunFailed) as info:
        run_scenario(scenario(three_fmu("Interrupting"), tmp_path, name="kbi", duration=0.5), tmp_path)
    assert info.value.status == "failed"
    msg = str(info.value)
    assert "\n" not in msg
    assert "controller raised at t=0.2 s: KeyboardInterrupt" in msg and "not a Ctrl-C" in msg
    with open_run(tmp_path / "kbi" / "run.h5") as f:
        assert run_info(f)["status"] == "failed"
        assert f["traces/time"].shape[0] >= 200  # the data up to the tick (0.2 s at 1 ms) kept


def test_icpwb_run_exits_1_not_130_for_a_controllers_keyboard_interrupt(fmu_dir, tmp_path):
    path = write(three_fmu("Interrupting"), tmp_path / "kbi.yaml", duration=0.5)
    proc = icpwb(["run", str(path)], tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "KeyboardInterrupt" in proc.stderr and "interrupted" not in proc.stderr


@pytest.mark.parametrize("cls, why", [
    ("PlainSummary", "summary() returned Opaque, not a dict; controller.value is Opaque"),
    ("PlainBlocks", "controller.state is Opaque")])
def test_a_summary_that_is_no_json_leaves_a_finished_run_complete(fmu_dir, tmp_path, cls, why):
    s = run_scenario(scenario(three_fmu(cls), tmp_path, name=cls.lower(), duration=0.5), tmp_path)
    assert s["status"] == "complete"
    on_disk = json.loads((tmp_path / cls.lower() / "summary.json").read_text())
    assert on_disk["status"] == "complete"
    assert "<Opaque>" in json.dumps(on_disk["controller"])
    assert on_disk["controller_summary_error"] == f"{why}: kept as its repr"
    if cls == "PlainBlocks":
        assert on_disk["controller"]["gain"] == 2.0  # the rest of the summary is kept
    with open_run(tmp_path / cls.lower() / "run.h5") as f:
        assert run_info(f)["status"] == "complete"


# --- batches -------------------------------------------------------------------------------
def test_the_batch_table_shows_the_time_a_crashed_run_reached(tmp_path):
    from fault_fmus import build_faulty_fmu, write_scenario

    fmu = build_faulty_fmu(tmp_path / "fmu")
    paths = [write_scenario(tmp_path / "ab.yaml", fmu, "abort", fault_time=0.5),
             write_scenario(tmp_path / "ok.yaml", fmu, duration=1.0)]
    proc = icpwb(["batch", *map(str, paths), "--out", str(tmp_path / "out")], tmp_path)
    assert proc.returncode == 1
    rows = {line.split()[0]: line.split() for line in proc.stdout.splitlines() if line.split()}
    assert rows["ab"][1] == "failed" and float(rows["ab"][2]) == 0.5  # not 0.0
    assert rows["ok"][1] == "complete" and float(rows["ok"][2]) == 1.0
    s = json.loads((tmp_path / "out" / "ab" / "summary.json").read_text())
    assert s["sim_time_s"] == pytest.approx(0.5) and s["error"].endswith("in doStep at t=0.50 s")
    # the file holds what was flushed before the crash, no more
    with open_run(tmp_path / "out" / "ab" / "run.h5") as f:
        t = f["traces/time"][:]
    assert s.get("recorded_time_s", s["sim_time_s"]) == (float(t[-1]) if t.size else 0.0)


# --- FMUs ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def faulty(tmp_path_factory) -> Path:
    from fault_fmus import build_faulty_fmu

    return build_faulty_fmu(tmp_path_factory.mktemp("faulty"))


def faulty_run(fmu: Path, tmp_path: Path, kind: str, loop: str = "python", cli: bool = False, **kw):
    from fault_fmus import write_scenario

    path = write_scenario(tmp_path / f"{kind}_{loop}.yaml", fmu, kind, plant_extra=f"master: {loop}", **kw)
    if cli:
        return icpwb(["run", str(path), "--out", str(tmp_path / "out")], tmp_path)
    from icpwb.cosim.config.scenario import load_scenario

    return run_scenario(load_scenario(path), tmp_path / "out")


@pytest.mark.parametrize("loop", ["python", "compiled"])
def test_a_failed_get_real_names_the_fmu_the_time_and_what_it_logged(faulty, tmp_path, loop):
    with pytest.raises(RunFailed) as info:
        faulty_run(faulty, tmp_path, "getreal", loop, fault_time=0.5, duration=1.0)
    assert str(info.value) == (f"getreal_{loop}: failed: Crashy: getReal failed: [ERROR] getReal: the outputs "
                               f"are lost (in the communication step from t=0.499 s)")
    with open_run(tmp_path / "out" / f"getreal_{loop}" / "run.h5") as f:
        assert run_info(f)["status"] == "failed"


@pytest.mark.parametrize("loop", ["python", "compiled"])
def test_an_fmu_leaving_a_thread_running_neither_crashes_the_run_nor_goes_unnamed(faulty, tmp_path, loop):
    """Unloading the library would crash the process in the thread (SIGSEGV while
    finishing, naming nothing): the library stays loaded, the run completes, and the
    warning names the FMUs freed with the thread still running."""
    proc = faulty_run(faulty, tmp_path, "thread", loop, cli=True, fault_time=0.5, duration=1.0)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "out" / f"thread_{loop}" / "summary.json").read_text())
    assert s["status"] == "complete" and s["sim_time_s"] == pytest.approx(1.0)
    lingering = [w for w in s["warnings"] if "thread(s) not started by the workbench" in w]
    # both are freed while Crashy's thread runs (which FMU started it cannot be told)
    assert {w.split(":")[0] for w in lingering} == {"Good", "Crashy"}
    with open_run(tmp_path / "out" / f"thread_{loop}" / "run.h5") as f:
        assert run_info(f)["status"] == "complete" and f["traces/time"].shape == (1001,)


def test_blas_pools_a_fit_starts_after_the_fork_are_not_counted_as_an_fmus_threads(fmu_dir, tmp_path):
    """A supervised learning run: BLAS starts its thread pools in the forked run process
    at the GP's first fit, long after the FMUs loaded; no FMU is said to leave threads."""
    from icpwb.cosim.config.scenario import SCENARIO_DIR

    proc = icpwb(["run", str(SCENARIO_DIR / "modulation_90bpm.yaml"), "--duration", "100",
                  "--out", str(tmp_path / "out")], tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "out" / "modulation_90bpm" / "summary.json").read_text())
    assert s["learning"]["iterations"] > 5  # GP fits ran (after the 5 random points)
    assert [w for w in s.get("warnings", []) if "thread(s)" in w] == []


@pytest.mark.parametrize("loop", ["python", "compiled"])
def test_an_fmu_closing_every_descriptor_is_not_blamed_on_the_output_nor_leaves_the_file_running(
        faulty, tmp_path, loop):
    proc = faulty_run(faulty, tmp_path, "closefds", loop, cli=True, fault_time=0.5, duration=1.0)
    assert proc.returncode == 1
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1
    assert ("the run file's descriptor was closed by code in the run process (an FMU or the "
            "controller closing descriptors it does not own)") in err and "Bad file descriptor" in err
    assert "no space" not in err
    run = tmp_path / "out" / f"closefds_{loop}"
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "failed"
    files = [p for p in run.glob("*.h5")] + [p for p in run.glob(".*.h5*")]
    assert files
    from icpwb.cosim.results.recorder import run_status

    assert {run_status(p) for p in files} == {"failed"}  # never left `running`


# --- FMU files -----------------------------------------------------------------------------
@pytest.mark.parametrize("edit, index", [
    (lambda x: x.replace('<Unknown index="1"/>', '<Unknown index="99"/>'), 99),
    (lambda x: x.replace('<Unknown index="1"/>', '<Unknown index="1" dependencies="7"/>'), 1),
])
def test_fmu_check_names_a_structure_index_out_of_range(tmp_path, edit, index):
    import c_fmus
    from icpwb.cosim.fmi.check import check_fmu

    fmu = c_fmus.build(c_fmus.STAIR, tmp_path, 2, ("cs",), name="Bad", xml_edit=edit)
    problems, _ = check_fmu(fmu)
    assert len(problems) == 1 and "list index" not in problems[0]
    assert problems[0].startswith(f"invalid modelDescription.xml (ModelStructure: an Unknown (index {index}) "
                                  f"refers to variable")
    assert problems[0].endswith("but ModelVariables has 2)")
    proc = icpwb(["fmu", "check", str(fmu)], tmp_path)
    assert proc.returncode != 0 and "list index" not in proc.stderr + proc.stdout


# --- supervision ---------------------------------------------------------------------------
# The forkserver only: a fresh interpreter's run is told its supervisor died, but may name
# it "terminated by SIGTERM" (PR_SET_PDEATHSIG fires when the parent *thread* that
# started it exits, while the process is still there).
@pytest.mark.parametrize("start_method", ["forkserver"])
def test_a_run_whose_supervisor_is_killed_stops_writing_and_closes_its_file(faulty, tmp_path, start_method):
    import signal
    import time

    from fault_fmus import SUPERVISED, alive, kill_all, pids_in, start, wait_until, write_scenario
    from icpwb.cosim.results.recorder import run_status

    path = write_scenario(tmp_path / "orphan.yaml", faulty, "none", duration=50000.0)  # minutes of wall time
    pidfile = tmp_path / "pids"
    proc = start(["-c", SUPERVISED, str(path), str(tmp_path / "out"), "5"], tmp_path,
                 FAULTY_FMU_PIDFILE=str(pidfile), ICPWB_SUPERVISOR_START=start_method)
    h5 = tmp_path / "out" / "orphan" / "run.h5"
    try:
        assert wait_until(lambda: h5.exists() and len(set(pids_in(pidfile))) == 1, 60)
        (child,) = set(pids_in(pidfile))
        time.sleep(1.5)  # stepping, a block or more written
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        assert wait_until(lambda: not alive(child), 5), "the run outlived its supervisor"
        size = h5.stat().st_size
        time.sleep(1.2)
        assert h5.stat().st_size == size  # it stopped writing
        assert run_status(h5) == "interrupted"  # closed by the run itself, not left running
        s = json.loads((h5.parent / "summary.json").read_text())
        assert s["status"] == "interrupted"
        assert s["error"] == "its supervisor died (SIGTERM from the kernel): stopped at once"
    finally:
        proc.kill()
        kill_all(pids_in(pidfile))
