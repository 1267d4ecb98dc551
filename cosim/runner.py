"""Run one scenario end to end: plant + controller -> master -> HDF5 + summary.json.

Every exit path (success, FMU failure, controller error, Ctrl-C, SIGTERM, full disk)
ends with the run file's status set and a summary.json beside it; data written before
the fault stays readable.
"""
from __future__ import annotations

import platform
import signal
import subprocess
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from .controller_api import ControllerError, finish, load_python_controller
from .fmu import FMUError
from .master import Interrupted, Master, StopFlag
from .metrics import beat_table, summarise
from .recorder import OutputError, Recorder, open_run, write_beats, write_json_atomic
from .scenario import Loaded, ScenarioError, parse_scenario

PACKAGES = ("icp-workbench", "numpy", "scipy", "fmpy", "casadi", "pymoca", "h5py", "pydantic")


class RunFailed(RuntimeError):
    """The run ended with status failed or interrupted; the message is one line."""

    def __init__(self, message: str, status: str, summary: dict):
        super().__init__(message)
        self.status = status
        self.summary = summary


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def git_revision() -> str:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return rev.stdout.strip() + ("-dirty" if dirty else "") if rev.returncode == 0 else "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"


def with_seed(loaded: Loaded, seed: int | None) -> Loaded:
    if seed is None:
        return loaded
    raw = dict(loaded.raw)
    raw["seed"] = seed
    return parse_scenario(raw, loaded.source, loaded.base_dir)


def make_controller(loaded: Loaded):
    """The controller a scenario asks for (None for type 'none')."""
    spec = loaded.scenario.controller
    if spec.type == "none":
        return None
    if spec.type == "python":
        return load_python_controller(spec.class_, spec.options)
    from control.tracking import from_scenario  # the tracking layer: pid, mpc, offset-free mpc

    try:
        tracking = from_scenario(loaded)
    except (TypeError, ValueError, OSError) as exc:
        raise ScenarioError(f"{loaded.source}: controller: {exc}".splitlines()[0]) from None
    sc = loaded.scenario
    if sc.learning is None:
        return tracking
    if spec.type != "offset_free_mpc":
        raise ScenarioError(f"{loaded.source}: learning: needs controller.type offset_free_mpc")
    from learning.loop import LearningController  # the learning layer on top

    icp = next((c for c in sc.plant.record or [] if c.endswith(".icp")), "Phantom.icp")
    return LearningController(tracking, sc.learning, sc.seed, icp_channel=icp,
                              final_periods=sc.learning.final_periods, energy=sc.learning.energy)


class _Signals:
    """Ctrl-C and SIGTERM set a stop flag that the master polls; a second Ctrl-C raises
    at once. Outside the main thread (e.g. a Dask worker) signals are left alone."""

    def __init__(self) -> None:
        self.flag = StopFlag()
        self.previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if signum == signal.SIGINT and self.flag.reason is not None:
            raise KeyboardInterrupt
        self.flag.reason = "interrupted by Ctrl-C" if signum == signal.SIGINT else "terminated by SIGTERM"

    def __enter__(self) -> "_Signals":
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def __exit__(self, *exc) -> bool:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        return False


def run_scenario(loaded: Loaded, out_dir: Path | None = None, progress=None,
                 controller=None) -> dict:
    """Run one (already expanded) scenario; returns its summary, raises RunFailed."""
    sc = loaded.scenario
    out_dir = (Path(out_dir) if out_dir is not None else loaded.base_dir / sc.output.dir).resolve()
    run_dir = out_dir / sc.name
    run_dir.mkdir(parents=True, exist_ok=True)
    h5_path, summary_path = run_dir / "run.h5", run_dir / "summary.json"
    summary_path.unlink(missing_ok=True)
    wall0 = time.perf_counter()
    status, error, recorder, master, counters = "failed", None, None, None, {}
    try:
        with _Signals() as signals:
            try:
                controller = controller if controller is not None else make_controller(loaded)
                master = Master(loaded, controller)
                recorder = Recorder(h5_path, {
                    "scenario": loaded.text, "scenario_source": loaded.source,
                    "scenario_name": sc.name, "seed": sc.seed, "versions": versions(),
                    "fmu_sha256": {u.name: u.sha256 for u in master.units},
                    "fmu_paths": {u.name: str(u.path) for u in master.units},
                    "git_revision": git_revision(), "undriven_inputs": master.undriven,
                    "unit_unchecked_connections": master.unchecked_units,
                })
                counters = master.run(recorder, progress, np.random.default_rng(sc.seed),
                                      signals.flag)
                status = "complete"
            except (KeyboardInterrupt, Interrupted) as exc:
                status, error = "interrupted", str(exc) or "interrupted by Ctrl-C"
            except (FMUError, ControllerError, ScenarioError) as exc:
                status, error = "failed", str(exc).splitlines()[0]
            except OutputError as exc:
                status, error = "failed", str(exc)
            except OSError as exc:
                status, error = "failed", f"output: {exc.strerror or exc} ({h5_path})"
            except Exception as exc:  # a bug or an unforeseen fault: still a clean record
                status, error = "failed", f"{type(exc).__name__}: {exc}".splitlines()[0]
            finally:
                if recorder is not None:
                    recorder.close(status, error, {"wall_time_s": time.perf_counter() - wall0})
                    if recorder.partial_error and status == "complete":
                        status, error = "failed", recorder.partial_error
                if master is not None:
                    master.close()
    except (KeyboardInterrupt, Interrupted) as exc:  # a second signal during clean-up
        status, error = "interrupted", str(exc) or "interrupted by Ctrl-C"
    wall = time.perf_counter() - wall0
    summary = {"scenario": sc.name, "status": status, "error": error, "seed": sc.seed,
               "run_file": str(h5_path) if recorder is not None else None,
               "wall_time_s": wall}
    if master is not None and master.unchecked_units:
        summary["warnings"] = [f"units not checked (an end declares none): {c}"
                               for c in master.unchecked_units]
    if recorder is not None:
        try:
            with open_run(h5_path) as f:
                summary |= summarise(f, loaded, dict(sc.plant.limits), wall)
                beats = beat_table(f)
            # A file HDF5 failed to write is only read from here on (see Recorder.close).
            if beats is not None and not recorder.broken:
                write_beats(h5_path, beats)
            if hasattr(controller, "write_results") and not recorder.broken:
                controller.write_results(h5_path)
        except Exception as exc:  # the file may be truncated by the fault itself
            summary["summary_error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    summary["constraint_violations"] = summary.get("constraint_violations", {}) | {
        "commands_clamped": counters.get("commands_clamped", 0)}
    if controller is not None:
        summary["controller"] = finish(controller)
        blocks = getattr(controller, "summary_blocks", None)
        for name, block in (blocks() if callable(blocks) else {}).items():
            summary[name] = (summary.get(name) or {}) | block
    write_json_atomic(summary_path, summary)
    if status != "complete":
        raise RunFailed(f"{sc.name}: {status}: {error}", status, summary)
    return summary
