"""Run one scenario end to end: plant + controller -> master -> HDF5 + summary.json.

Every exit path (success, FMU failure, controller error, Ctrl-C, SIGTERM, full disk)
ends with the run file's status set and a summary.json beside it; data written before
the fault stays readable.
"""
from __future__ import annotations

import inspect
import math
import os
import platform
import signal
import subprocess
import time
import traceback
from importlib import metadata
from pathlib import Path

import numpy as np

from icpwb.cosim.fmi.fmu import FMUError, lingering_threads
from icpwb.errors import RunFailed  # noqa: F401 (callers import it from here)
from icpwb.cosim.step.master import HB_OTHER, HB_PHASE, HB_WHAT, Interrupted, Master, StopFlag
from icpwb.cosim.step.stepper import HB_CONTROLLER, HB_TIME
from icpwb.cosim.results.metrics import beat_table, summarise
from icpwb.cosim.results.beats import COLUMNS as BEAT_COLUMNS
from icpwb.cosim.plugins import (
    Controller,
    ControllerError,
    ControllerIO,
    PluginError,
    as_controller,
)
from icpwb.cosim.results.recorder import OutputError, Recorder, write_json_atomic
from icpwb.cosim.config.scenario import Loaded, ScenarioError, parse_scenario
from .preflight import Checked, import_controller_class, preflight
from .process import parent_death
from .stopping import SignalTrap

PACKAGES = ("icp-workbench", "numpy", "scipy", "fmpy", "casadi", "pymoca", "h5py", "pydantic",
            "scikit-optimize", "daqp", "osqp")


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
    return loaded if seed is None else with_overrides(loaded, {"seed": seed})


def with_overrides(loaded: Loaded, values: dict[str, object]) -> Loaded:
    """The scenario with dotted keys set ('duration', 'plant.pacing', ...) and validated
    again (a bad value: a ScenarioError naming the field); the run file records the
    scenario as run."""
    if not values:
        return loaded
    raw = dict(loaded.raw)
    for key, value in values.items():
        *parents, last = key.split(".")
        node = raw
        for part in parents:
            child = node.get(part)
            node[part] = node = dict(child) if isinstance(child, dict) else {}
        node[last] = value
    out = parse_scenario(raw, loaded.source, loaded.base_dir)
    out.sweep = dict(loaded.sweep)
    return out


def load_python_controller(spec: str, options: dict) -> Controller:
    """Instantiate 'module:Class' (controller type python) with controller.options."""
    cls = import_controller_class(spec)  # its contract checked before anything is called
    try:
        inspect.signature(cls).bind(**options)
    except TypeError as exc:
        raise ControllerError(f"controller.options do not fit {spec}: {exc}") from None
    except ValueError:
        pass  # no signature to check (a builtin): let the call decide
    try:
        ctrl = cls(**options)
    except Exception as exc:
        raise ControllerError(f"controller {spec} raised in __init__: "
                              f"{type(exc).__name__}: {exc}".splitlines()[0]) from None
    return as_controller(ctrl, f"controller {spec}")


def make_controller(loaded: Loaded, say=None) -> Controller | None:
    """The controller a scenario asks for (None for type 'none'): a python class, or a
    registered plug-in with a learner attached when the scenario has a learning section."""
    spec, sec = loaded.scenario.controller, loaded.sections
    if spec.type == "none":
        return None
    if spec.type == "python":
        return load_python_controller(spec.class_, spec.options)
    ctx = loaded.context(say)
    try:
        ctrl = sec.controller.build(sec.options, sec.reference,
                                    ControllerIO(spec.measurements, spec.actuator), ctx)
    except (TypeError, ValueError, OSError, PluginError) as exc:
        raise ScenarioError(f"{loaded.source}: controller: {exc}".splitlines()[0]) from None
    if sec.learner is not None:
        try:  # the learner's messages name their own field (learning.magnitude_mm: ...)
            ctrl = sec.learner.attach(ctrl, sec.learning, ctx)
        except (TypeError, ValueError, OSError, PluginError) as exc:
            raise ScenarioError(f"{loaded.source}: {exc}".splitlines()[0]) from None
    return as_controller(ctrl, f"controller '{spec.type}'")


def strict_json(data, path: str = "", found: list | None = None):
    """`data` with every non-finite float replaced by None (JSON has no NaN); the paths
    of the replaced values are appended to `found`."""
    if isinstance(data, dict):
        return {k: strict_json(v, f"{path}.{k}" if path else str(k), found) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [strict_json(v, f"{path}[{i}]", found) for i, v in enumerate(data)]
    if isinstance(data, (float, np.floating)):
        if not math.isfinite(data):
            if found is not None:
                found.append(path)
            return None
        return float(data)
    if isinstance(data, np.integer):
        return int(data)
    return data


def debug_traceback() -> None:
    """With `icpwb --debug` (ICPWB_DEBUG=1 in the run's environment, also in its child
    process): the traceback of the exception being handled, on stderr."""
    if os.environ.get("ICPWB_DEBUG"):
        traceback.print_exc()


def run_summary(loaded: Loaded, status: str, error: str | None, run_file: Path | None,
                wall_s: float, blocks: dict | None = None) -> dict:
    """A summary.json's skeleton: scenario, status, error, seed, sweep (a sweep point's
    swept key -> value; empty outside a sweep), scenario_sha256, run_file, wall_time_s,
    then the result blocks read from the run file (`blocks`), with the real time factor
    over the whole wall time and constraint_violations always present."""
    sc = loaded.scenario
    summary = {"scenario": sc.name, "status": status, "error": error, "seed": sc.seed,
               "sweep": dict(getattr(loaded, "sweep", {})),
               "scenario_sha256": loaded.digest(),
               "run_file": str(run_file) if run_file is not None else None, "wall_time_s": wall_s}
    for key, value in (blocks or {}).items():
        summary.setdefault(key, value)
    if "sim_time_s" in summary:
        summary["real_time_factor"] = summary["sim_time_s"] / wall_s if wall_s > 0 else None
    summary["constraint_violations"] = dict(summary.get("constraint_violations") or {})
    return summary


def write_summary(path: Path, summary: dict) -> dict:
    """summary.json as strict JSON; non-finite values become null and are listed."""
    found: list[str] = []
    clean = strict_json(summary, found=found)
    if found:
        clean["non_finite_values"] = found
    write_json_atomic(path, clean)
    return clean


class _Signals(SignalTrap):
    """Ctrl-C, SIGTERM and SIGHUP set a stop flag that the master polls; a second Ctrl-C raises
    at once. Outside the main thread (e.g. a Dask worker) signals are left alone."""

    def __init__(self) -> None:
        super().__init__(self._handle, keep_ignored=False)
        self.flag = StopFlag()

    def _handle(self, signum: int) -> None:
        if signum == signal.SIGINT and self.flag.reason is not None:
            raise KeyboardInterrupt
        self.flag.reason = ("interrupted by Ctrl-C" if signum == signal.SIGINT
                            else f"terminated by {signal.Signals(signum).name}")
        gone = parent_death() if signum == signal.SIGTERM else None
        if gone:
            self.flag.reason = f"{gone} died (SIGTERM from the kernel): stopped at once"


def run_scenario(loaded: Loaded, out_dir: Path | None = None, progress=None,
                 controller=None, heartbeat=None, say=None, checked: Checked | None = None) -> dict:
    """Run one (already expanded) scenario; returns its summary, raises RunFailed.

    What the scenario references is checked first (icpwb.cosim.run.preflight; a
    ScenarioError, and no run folder, for a mistake) unless `checked` holds that check's
    result. `heartbeat`: 4 shared floats for a supervisor (see Master.run); `say`: where
    the controller's progress lines go (None: nowhere).
    """
    sc = loaded.scenario
    checked = checked if checked is not None else preflight(loaded)
    out_dir = loaded.output_root(out_dir)
    run_dir = out_dir / sc.name
    run_dir.mkdir(parents=True, exist_ok=True)
    h5_path, summary_path = run_dir / "run.h5", run_dir / "summary.json"
    summary_path.unlink(missing_ok=True)
    hb = heartbeat if heartbeat is not None else [0.0] * 4
    hb[HB_WHAT] = HB_OTHER
    wall0 = time.perf_counter()
    status, error, recorder, master, counters = "failed", None, None, None, {}
    results: dict = {}
    beats = None
    try:
        with _Signals() as signals:
            try:
                controller = controller if controller is not None else make_controller(loaded, say)
                master = Master(loaded, controller, checked.paths)
                controller = master.controller
                recorder = Recorder(h5_path, {
                    "scenario": loaded.text, "scenario_source": loaded.source,
                    "scenario_name": sc.name, "scenario_sha256": loaded.digest(), "seed": sc.seed,
                    "versions": versions(),
                    "fmu_sha256": {u.name: u.sha256 for u in master.units},
                    "fmu_paths": {u.name: str(Path(u.path).resolve()) for u in master.units},
                    "git_revision": git_revision(), "undriven_inputs": master.undriven,
                    "unit_unchecked_connections": master.unchecked_units,
                    "roles": dict(sc.roles),
                    "references": dict(controller.references) if controller else {},
                    "limits": {k: [lim.channel, lim.min, lim.max] for k, lim in sc.limits.items()},
                    "controller_type": sc.controller.type,
                }, compress=sc.output.compress)
                beats = recorder.table("beats", list(BEAT_COLUMNS))
                counters = master.run(recorder, progress, np.random.default_rng(sc.seed),
                                      signals.flag, hb)
                status = "complete"
            except (KeyboardInterrupt, Interrupted) as exc:
                status, error = "interrupted", str(exc) or "interrupted by Ctrl-C"
                raised = _raised_by_code(exc, signals.flag, hb, master)
                if raised:
                    status, error = "failed", raised
            except (FMUError, ControllerError, ScenarioError, PluginError) as exc:
                status, error = "failed", str(exc).splitlines()[0]
                debug_traceback()
            except OutputError as exc:
                status, error = "failed", _output_blame(str(exc), hb)
            except OSError as exc:
                status, error = "failed", f"output: {exc.strerror or exc} ({h5_path})"
            except SystemExit as exc:  # a controller calling sys.exit must not end us quietly
                status, error = "failed", f"the controller called sys.exit({exc.code})"
            except Exception as exc:  # a bug or an unforeseen fault: still a clean record
                status, error = "failed", f"{type(exc).__name__}: {exc}".splitlines()[0]
                debug_traceback()
            finally:
                hb[HB_WHAT], hb[HB_PHASE] = HB_OTHER, 2.0
                if recorder is not None:
                    results = _finish(recorder, status, error, loaded, controller, beats,
                                      time.perf_counter() - wall0,
                                      _stop_fields(counters) | _pacing_fields(master))
                    if recorder.partial_error and status == "complete":
                        status, error = "failed", recorder.partial_error
                if master is not None:
                    master.close()
    except (KeyboardInterrupt, Interrupted) as exc:  # a second signal during clean-up
        status, error = "interrupted", str(exc) or "interrupted by Ctrl-C"
    wall = time.perf_counter() - wall0
    summary = run_summary(loaded, status, error, recorder.path if recorder is not None else None, wall,
                          results)
    summary["constraint_violations"] |= {"commands_clamped": counters.get("commands_clamped", 0)}
    summary |= _stop_fields(counters)
    warnings = list(checked.warnings)
    if master is not None:
        warnings += [f"units not checked (an end declares none): {c}" for c in master.unchecked_units]
        warnings += list(master.interface_warnings)
        warnings += lingering_threads()
        if master.unit_conversions:
            summary["unit_conversions"] = list(master.unit_conversions)
    if warnings:
        summary["warnings"] = warnings
    if "master_loop" in counters:  # which stepping loop ran, and why not the compiled one
        summary["master_loop"] = counters["master_loop"]
        if counters.get("master_loop_reason"):
            summary["master_loop_reason"] = counters["master_loop_reason"]
    if controller is not None:
        summary |= _controller_blocks(controller, summary)
        slow = _slow_tick(summary.get("controller_timing_us") or {}, sc.controller.period)
        if slow:
            summary["controller_timing_us"]["over_period"] = True
            summary.setdefault("warnings", []).append(slow)
    summary |= _pacing_blocks(_pacing_fields(master), summary)
    summary = write_summary(summary_path, summary)
    if status != "complete":
        raise RunFailed(f"{sc.name}: {status}: {error}", status, summary)
    return summary


def _output_blame(error: str, hb) -> str:
    """An output error in words: a write failing with EBADF is no disk fault but a
    descriptor the run file lost to code in the run process (an FMU or a controller
    closing descriptors it does not own)."""
    if "Bad file descriptor" not in error:
        return error
    return (f"the run file's descriptor was closed by code in the run process (an FMU or the "
            f"controller closing descriptors it does not own), by t={hb[HB_TIME]:.6g} s; {error}")


def _raised_by_code(exc: BaseException, flag: StopFlag, hb, master) -> str | None:
    """The error of a KeyboardInterrupt that no signal caused (None: a real Ctrl-C). The
    signal handler raises only after a first Ctrl-C set the stop flag, so one raised
    with the flag unset came from the run's own code: a controller, a plug-in or an FMU
    callback, named from the heartbeat."""
    if not isinstance(exc, KeyboardInterrupt) or flag.reason is not None:
        return None
    what, t = int(hb[HB_WHAT]), hb[HB_TIME]
    units = getattr(master, "units", None) or []
    if what == int(HB_CONTROLLER):
        who = f"controller raised at t={t:.6g} s"
    elif 0 <= what < len(units):
        who = f"{units[what].name} raised at t={t:.6g} s"
    else:
        who = "the run's own code raised (a controller or plug-in, outside its tick)"
    return f"{who}: KeyboardInterrupt (not a Ctrl-C: no signal was received)"


def _stop_fields(counters: dict) -> dict:
    """Why and when the stepping ended (duration, controller_finished, fmu_terminated:
    then which FMU and what it said), for summary.json and /run_end."""
    keys = ("stop_reason", "stop_time_s", "stopped_by", "stop_message")
    return {k: counters[k] for k in keys if k in counters}


def _pacing_fields(master: Master | None) -> dict:
    """{"pacing": mode, period, limit, the ticks' lateness and the paced wall time} of a
    run under real-time pacing (also a failed one), else {}."""
    pacer = master.pacer if master is not None else None
    if pacer is None:
        return {}
    sc = master.sc
    return {"pacing": {"mode": sc.plant.pacing, "period_s": pacer.period_ns / 1e9,
                       "max_lateness_ms": sc.plant.max_lateness_ms, **pacer.summary()}}


def _pacing_blocks(fields: dict, summary: dict) -> dict:
    """summary.json's `pacing` block and `controller.lateness_us` (p50, p99, max, n,
    overruns) from `_pacing_fields`."""
    if not fields:
        return {}
    pacing = dict(fields["pacing"])
    late = {k: pacing.pop(k) for k in ("p50", "p99", "max", "n", "overruns")}
    controller = summary.get("controller")
    controller = dict(controller) if isinstance(controller, dict) else {}
    return {"pacing": pacing, "controller": controller | {"lateness_us": late}}


def _finish(recorder: Recorder, status: str, error, loaded: Loaded, controller, beats,
            wall: float, stop: dict | None = None) -> dict:
    """Summarise from the open file, append /beats, then close it: the file is never
    reopened, so readers holding it cannot make a finished run fail."""
    sc = loaded.scenario
    results: dict = {}
    try:
        recorder.flush()
        if not recorder.broken:
            f = recorder.file
            refs = dict(controller.references) if controller is not None else {}
            table = beat_table(f, dict(sc.roles))  # computed once: summary and /beats
            results = summarise(f, dict(sc.roles), sc.limits, refs, wall, table)
            if beats is not None and table is not None and table["p2p"].size:
                beats.extend(np.column_stack([table[name] for name, _ in BEAT_COLUMNS]))
    except Exception as exc:  # the file may be damaged by the fault itself
        results["summary_error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    recorder.close(status, error, {"wall_time_s": wall, **(stop or {})})
    return results


def _slow_tick(timing: dict, period_s: float) -> str | None:
    """A warning when the controller's tick p99 exceeds its period: on a real bench it
    could not keep up."""
    p99 = timing.get("p99")
    if p99 is None or not p99 > period_s * 1e6:
        return None
    return (f"controller tick p99 {p99:.0f} us exceeds its period {period_s * 1e6:.0f} us: "
            f"it could not keep up in real time")


def _controller_blocks(controller: Controller, summary: dict) -> dict:
    """The controller's own summary blocks; a controller raising here leaves the run as it
    is, with the error in the summary."""
    out: dict = {}
    odd: list[str] = []
    try:
        own = controller.summary()
        if not isinstance(own, dict):
            odd.append(f"summary() returned {type(own).__name__}, not a dict")
            own = {"value": own}
        out["controller"] = _json_plain(own, "controller", odd)
        for name, block in controller.summary_blocks().items():
            out[name] = (summary.get(name) or {}) | _json_plain(dict(block), name, odd)
    except Exception as exc:
        out["controller_summary_error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    if odd and "controller_summary_error" not in out:
        out["controller_summary_error"] = "; ".join(odd[:3]) + ": kept as its repr"
    return out


def _json_plain(value, path: str, odd: list[str]):
    """`value` with what JSON cannot carry (any object but dict, list, str, number, bool,
    None and numpy scalars or arrays) replaced by its repr, each such path in `odd`: a
    controller's summary must not make a finished run's summary.json fail to write."""
    if isinstance(value, dict):
        return {str(k): _json_plain(v, f"{path}.{k}", odd) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_plain(v, f"{path}[{i}]", odd) for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _json_plain(value.tolist(), path, odd)
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    odd.append(f"{path} is {type(value).__name__}")
    return repr(value)
