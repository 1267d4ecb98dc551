"""Supervised runs: the simulation runs in a child process; the parent always ends the record.

A foreign FMU can take its host process down (a segfault, `abort()`, `exit()`) or never
return from `fmi2DoStep`. So `run_supervised` runs `icpwb.cosim.run.runner.run_scenario` in a
child process and watches it through a heartbeat of four shared float64s: the simulated
time of the step in progress, what runs (the FMU's index in plant.fmus order, -1 the
controller, -2 anything else), the number of completed steps, the phase (0 setup,
1 stepping, 2 finishing).

- The child sends back what `run_scenario` returned or raised: a run that ends by itself
  ends as it would unsupervised.
- A child killed by a signal ends the run `failed`, for example ``Crashy: FMU crashed
  (SIGSEGV) in doStep at t=1.50 s``, with a strict-JSON summary.json written here. The
  run file is never reopened for writing (HDF5 refuses a file whose SWMR writer died):
  the bytes of its fixed-size /run_end and /status datasets are overwritten in place,
  which touches no metadata, so every flushed sample stays readable.
- A watchdog: an FMU call or a controller tick that has not returned after
  `watchdog_s` wall seconds (`plant.watchdog_s`, default 60) gets the child killed and
  the run `failed`: ``watchdog: Crashy (doStep) did not return within 60 s at t=0.50 s``.
- SIGINT and SIGTERM (in the main thread), or a `StopRequest` from another thread, are
  forwarded to the child, which stops cleanly and records `interrupted` itself; a child
  that has not stopped within `grace_s` (5 s) is killed and recorded `interrupted`.
  What to do at each look at the heartbeat is decided by `decide`, a pure function.
- No orphans: the child leads its own session (a terminal's Ctrl-C reaches the
  supervisor only, which forwards it), the kernel sends it SIGTERM when its parent dies
  (PR_SET_PDEATHSIG: the run stops and closes its file `interrupted`; one that cannot is
  ended 2 s later), and its process group is killed when supervision ends.

The child, its link and its heartbeat are `icpwb.cosim.run.process.Child` (forked from a
forkserver with the workbench preloaded, or a fresh interpreter inside Dask's daemonic
workers). Post-mortem work on a dead child's file runs in another child with a timeout,
so that a damaged file cannot hang the supervisor.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from icpwb.cosim.step.master import HB_CONTROLLER, HB_PHASE, HB_STEPS, HB_TIME, HB_WHAT
from icpwb.cosim.config.plant import fmu_paths
from icpwb.cosim.config.scenario import parse_scenario
from icpwb.cosim.fmi.fmu import sha256
from icpwb.cosim.results import recorder
from icpwb.cosim.results.metrics import summarise
from .preflight import Checked, preflight
from .process import Child, send
from .runner import RunFailed, run_scenario, run_summary, write_summary
from .stopping import SignalTrap

PHASES = {0: "setup", 1: "stepping", 2: "finishing"}
CALLS = {0: "initialisation", 1: "doStep", 2: "termination"}
CONTROLLER_CALLS = {0: "reset", 1: "tick", 2: "finish"}

DEFAULT_WATCHDOG_S = 60.0
DEFAULT_GRACE_S = 5.0
POST_MORTEM_TIMEOUT_S = 60.0
POLL_S = 0.05


class StopRequest:
    """Ask supervised runs to stop, from any thread (e.g. a batch's signal handler).

    Each `set` counts: the first one is forwarded to the child as `signum`, later ones
    are forwarded again (a second Ctrl-C makes a run stop at once)."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signum = signal.SIGTERM
        self.count = 0

    def set(self, signum: int = signal.SIGTERM) -> None:
        if not self.count:
            self.signum = signum
        self.count += 1
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)


# ------------------------------------------------------------------ wording
def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def fmt_time(t: float) -> str:
    """1.5 -> '1.50', 0.851 -> '0.851' (at least two decimals, no false precision)."""
    if not math.isfinite(t):
        return str(t)
    return f"{t:.2f}" if abs(t * 100 - round(t * 100)) < 1e-6 else f"{t:.6g}"


def fmu_sha256s(loaded) -> dict[str, str]:
    """sha256 of each FMU file of the plant (a builtin:<Model> path may build it)."""
    return {name: sha256(path) for name, path in fmu_paths(loaded).items()}


def watchdog_default(loaded, watchdog_s: float | None = None) -> float:
    """The parameter, else the scenario's plant.watchdog_s, else 60 s."""
    if watchdog_s is not None:
        return float(watchdog_s)
    value = getattr(loaded.scenario.plant, "watchdog_s", None)
    return float(value) if value else DEFAULT_WATCHDOG_S


def _who(hb: Sequence[float], names: list[str]) -> tuple[str, str]:
    """(what was running, which call) from a heartbeat reading."""
    what, phase = int(hb[HB_WHAT]), int(hb[HB_PHASE])
    if 0 <= what < len(names):
        return names[what], CALLS.get(phase, "a call")
    if what == int(HB_CONTROLLER):
        return "controller", CONTROLLER_CALLS.get(phase, "a call")
    return "", PHASES.get(phase, "unknown phase")


def _death_message(code: int, hb: Sequence[float], names: list[str]) -> str:
    who, call = _who(hb, names)
    t = fmt_time(hb[HB_TIME])
    if code < 0:
        sig = signal_name(-code)
        if who == "controller":
            return f"controller crashed ({sig}) in its {call} at t={t} s"
        if who:
            return f"{who}: FMU crashed ({sig}) in {call} at t={t} s"
        if -code == signal.SIGKILL:
            return f"run process killed (SIGKILL, e.g. out of memory) during {call} at t={t} s"
        return f"run process crashed ({sig}) during {call} at t={t} s"
    if who == "controller":
        return f"controller ended the run process (exit code {code}) in its {call} at t={t} s"
    if who:
        return f"{who}: FMU ended the run process (exit code {code}) in {call} at t={t} s"
    return f"run process exited with code {code} and no result during {call} at t={t} s"


def _watchdog_message(hb: Sequence[float], names: list[str], watchdog_s: float) -> str:
    who, call = _who(hb, names)
    return (f"watchdog: {who or 'the run'} ({call}) did not return within {watchdog_s:g} s "
            f"at t={fmt_time(hb[HB_TIME])} s")


def _stop_reason(signum: int) -> str:
    return "interrupted by Ctrl-C" if signum == signal.SIGINT else f"terminated by {signal_name(signum)}"


def _grace_message(signum: int, hb: Sequence[float], names: list[str], grace_s: float) -> str:
    who, call = _who(hb, names)
    return (f"{_stop_reason(signum)}; the run did not stop within {grace_s:g} s"
            f"{f' ({who} in {call})' if who else ''} and was killed at t={fmt_time(hb[HB_TIME])} s")


# ------------------------------------------------------------------ the watch loop's decision
WAIT, FORWARD, WATCHDOG, GRACE_OVER = "wait", "forward", "watchdog", "grace_over"


@dataclass(frozen=True)
class Limits:
    """How long the watch loop lets a call run and a stopped run take to stop."""

    watchdog_s: float = DEFAULT_WATCHDOG_S  # an FMU call or controller tick may take this long
    grace_s: float = DEFAULT_GRACE_S        # a stopped run may take this long to stop


@dataclass(frozen=True)
class Watch:
    """What the watch loop remembers between two heartbeat readings."""

    since: float                                 # when `key` last changed (monotonic s)
    key: tuple[float, float] | None = None       # (what runs, completed steps)
    forwarded: int = 0                           # stop requests forwarded so far
    stop_signum: int | None = None               # the first one forwarded
    kill_at: float | None = None                 # end of the grace period after it


@dataclass(frozen=True)
class Decision:
    """What the watch loop does after one look at the child."""

    action: str            # WAIT | FORWARD (send `signum`) | WATCHDOG | GRACE_OVER (kill)
    signum: int | None = None


def decide(state: Watch, hb: Sequence[float], now: float, stops: tuple[int, int],
           limits: Limits) -> tuple[Watch, Decision]:
    """One look at a running child: the next state and what to do.

    `hb`: the heartbeat reading; `now`: the monotonic clock; `stops`: (stop requests made
    so far, the signal to forward). A call counts as hung when neither what runs nor the
    completed steps changed for `limits.watchdog_s` while an FMU or the controller runs.
    A stop that has not ended the child `limits.grace_s` after the first one kills it."""
    key = (hb[HB_WHAT], hb[HB_STEPS])
    if key != state.key:
        state = replace(state, key=key, since=now)
    wanted, signum = stops
    forward = wanted > state.forwarded
    if forward:
        first = state.stop_signum is None
        state = replace(state, forwarded=wanted,
                        stop_signum=signum if first else state.stop_signum,
                        kill_at=now + limits.grace_s if first else state.kill_at)
    if state.kill_at is not None and now >= state.kill_at:
        return state, Decision(GRACE_OVER)
    if hb[HB_WHAT] >= HB_CONTROLLER and now - state.since > limits.watchdog_s:
        return state, Decision(WATCHDOG)
    if forward:
        return state, Decision(FORWARD, signum)
    return state, Decision(WAIT)


def _stops(requests) -> tuple[int, int]:
    """(stop requests made so far, the signal of the first) over StopRequest-like objects."""
    wanted, signum = 0, None
    for req in requests:
        if req is not None and req.is_set():
            wanted += max(1, getattr(req, "count", 1))
            signum = signum or getattr(req, "signum", signal.SIGTERM)
    return wanted, signum or signal.SIGTERM


# ------------------------------------------------------------------ run files of dead runs
def mark_run_file(path: Path, status: str, error: str | None, extra: dict | None = None) -> str:
    """Record a dead run's end in its file without reopening it for writing; returns how.

    HDF5 refuses to reopen a file whose SWMR writer died (until h5clear), and a reader's
    lock refuses it too. So the bytes of the two fixed-size, contiguous datasets that a
    run file reserves for its end, /run_end (JSON: status, finished, error, ...) and
    /status, are overwritten in place. That touches no metadata: every sample stays."""
    path = Path(path)
    if not path.exists():
        return "no run file"
    spots = {}
    try:
        with recorder.open_run(path) as f:
            for name in ("run_end", "status"):
                if name not in f:
                    continue
                ds = f[name]
                offset = ds.id.get_offset()
                if (ds.shape == (1,) and ds.dtype.kind == "S" and ds.chunks is None
                        and ds.compression is None and offset is not None):
                    spots[name] = (offset, ds.dtype.itemsize)
    except Exception as exc:
        return f"not marked: cannot read it ({type(exc).__name__}: {exc})".splitlines()[0]
    if "status" not in spots:
        return "not marked: its /status is not a contiguous string dataset"
    values = {"status": status.encode()}
    if "run_end" in spots:
        values["run_end"] = recorder.run_end_bytes(status, error,
                                                   {"ended_by": "supervisor", **(extra or {})})
    fd = os.open(path, os.O_WRONLY)
    try:
        for name in ("run_end", "status"):  # /status last: it is what readers look at
            if name in values:
                offset, size = spots[name]
                os.pwrite(fd, values[name][:size].ljust(size, b"\0"), offset)
        os.fsync(fd)
    finally:
        os.close(fd)
    got = recorder.run_status(path)
    return "marked in place" if got == status else f"not marked: it reads back '{got}'"


def _file_blocks(loaded, h5: Path, wall: float) -> dict:
    """The result blocks of a dead run's file, as far as the file allows."""
    sc = loaded.scenario
    with recorder.open_run(h5) as f:
        traces = f["traces"] if "traces" in f else {}
        n = min((traces[c].shape[0] for c in traces), default=0)  # channels a block apart
        out = {"sim_time_s": float(traces["time"][n - 1]) if n else 0.0, "samples": n}
        try:
            refs = json.loads(f.attrs.get("references", "{}"))
            out |= {k: v for k, v in summarise(f, dict(sc.roles), sc.limits, refs, wall).items()
                    if k != "sim_time_s"}
        except Exception as exc:
            out["summary_error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    return out


def _job_loaded(job: dict):
    loaded = parse_scenario(job["raw"], job["source"], Path(job["base_dir"]))
    loaded.sweep = dict(job.get("sweep") or {})  # a sweep point's values, for its summary
    return loaded


def _run_job(job: dict, link: Connection, hb: np.ndarray) -> None:
    """In the child: the run, its outcome sent back ('ok', summary) or ('failed', ...)."""
    loaded = _job_loaded(job)
    say = (lambda text: link.send(("say", str(text)))) if job["say"] else None
    checked = Checked({k: Path(v) for k, v in job["fmu_paths"].items()}, job["warnings"])
    try:
        send(link, ("ok", run_scenario(loaded, Path(job["out_dir"]), heartbeat=hb, say=say,
                                       checked=checked)))
    except RunFailed as exc:
        send(link, ("failed", str(exc), exc.status, exc.summary))


def _post_mortem_job(job: dict, link: Connection, hb: np.ndarray) -> None:
    """In the child: mark a dead run's file and read the result blocks it holds."""
    h5 = Path(job["h5"])
    marked = mark_run_file(h5, job["status"], job["error"], {"wall_time_s": job["wall"]})
    try:
        blocks = _file_blocks(_job_loaded(job), h5, job["wall"])
    except Exception as exc:
        blocks = {"summary_error": f"{type(exc).__name__}: {exc}".splitlines()[0]}
    send(link, ("ok", {"marked": marked, "blocks": blocks}))


# ------------------------------------------------------------------ supervision
def _job(loaded, **fields) -> dict:
    """The scenario for a child (it parses it again), and `fields`."""
    return {"raw": loaded.raw, "source": loaded.source, "base_dir": str(loaded.base_dir),
            "sweep": getattr(loaded, "sweep", {}), **fields}


def _call(callback, value) -> None:
    """A progress bar or a printer that fails must not take the run with it."""
    if callback is not None:
        try:
            callback(value)
        except Exception:
            pass


def _take(child: Child, say: Callable[[str], None] | None) -> tuple | None:
    """The child's outcome among the messages read so far (None: none yet); its
    progress lines go to `say`."""
    outcome = None
    for msg in child.messages:
        if msg[0] == "say":
            _call(say, msg[1])
        elif outcome is None:
            outcome = msg
    child.messages.clear()
    return outcome


@dataclass
class _Ending:
    """How a supervised child ended."""

    outcome: tuple | None           # its last message: ('ok', summary) | ('failed', ...) | ('error', ...)
    code: int                       # its exit code (negative: the signal)
    hb: tuple                       # the last heartbeat reading
    action: str = WAIT              # WATCHDOG or GRACE_OVER when the parent killed it
    stop_signum: int | None = None  # the first stop forwarded to it
    last_t: float = -1.0            # the last simulated time reported to `progress`


def _supervise(child: Child, limits: Limits, stop_requests, progress, say) -> _Ending:
    """Watch `child` until it answers, exits or is killed; forward stops."""
    state = Watch(since=time.monotonic())
    last_t, outcome, killed = -1.0, None, WAIT
    while True:
        child.read(POLL_S)
        outcome = _take(child, say) or outcome
        hb = child.heartbeat.read()
        if outcome is not None or child.exited():
            break
        if progress is not None and hb[HB_TIME] > last_t and hb[HB_PHASE] >= 1.0:
            last_t = hb[HB_TIME]
            _call(progress, last_t)
        state, decision = decide(state, hb, time.monotonic(), _stops(stop_requests), limits)
        if decision.action == FORWARD:
            child.send_signal(decision.signum)
        elif decision.action in (WATCHDOG, GRACE_OVER):
            killed = decision.action
            child.kill_group()
            break
    code = child.finish()
    outcome = outcome or _take(child, say)
    return _Ending(outcome, code, child.heartbeat.read(), killed, state.stop_signum, last_t)


def _dead_run(end: _Ending, names: list[str], limits: Limits) -> tuple[str, str]:
    """(status, error) of a child that gave no result."""
    if end.action == WATCHDOG:
        return "failed", _watchdog_message(end.hb, names, limits.watchdog_s)
    if end.action == GRACE_OVER:
        return "interrupted", _grace_message(end.stop_signum, end.hb, names, limits.grace_s)
    if end.stop_signum is not None:
        return "interrupted", f"{_stop_reason(end.stop_signum)} (the run process ended without a result)"
    if end.outcome is not None:  # the child reported an error outside run_scenario
        return "failed", end.outcome[2]
    return "failed", _death_message(end.code, end.hb, names)


def _own_record(summary_path: Path) -> dict | None:
    """The summary a child wrote before it died, if it did: it stands."""
    try:
        written = json.loads(summary_path.read_text())
    except (OSError, ValueError):
        return None
    return written if isinstance(written, dict) and "status" in written else None


def _supervisor_block(end: _Ending, names: list[str], limits: Limits, marked: str) -> dict:
    hb, code = end.hb, end.code
    ended_by = {WATCHDOG: "watchdog", GRACE_OVER: "stop"}.get(end.action)
    return {
        "exit": signal_name(-code) if code < 0 else code,
        "ended_by": ended_by or ("crash" if code < 0 else "exit"),
        "heartbeat": {"time_s": hb[HB_TIME], "running": _who(hb, names)[0] or None,
                      "phase": PHASES.get(int(hb[HB_PHASE])), "steps": int(hb[HB_STEPS])},
        "run_file": marked,
        "watchdog_s": limits.watchdog_s,
    }


def _not_left_running(run_dir: Path, status: str, error: str | None) -> None:
    """A run that ended without closing its file (its descriptor lost, say) must not
    leave it `running`: it is marked in place, as a dead run's is."""
    if status == "complete":  # the child said so: its file is its own record
        return
    h5 = run_dir / "run.h5"
    for path in (recorder.setup_name(h5), h5):
        if path.exists() and recorder.run_status(path) == "running":
            mark_run_file(path, status, error)
            return


def _reached(blocks: dict, hb) -> dict:
    """The blocks with sim_time_s the time the run reached (its heartbeat), when that is
    beyond what its file holds (a child dies with up to a second unflushed); the file's
    own last time is then recorded_time_s."""
    reached, recorded = float(hb[HB_TIME]), blocks.get("sim_time_s")
    if math.isfinite(reached) and reached > (recorded or 0.0):
        blocks = {**blocks, "sim_time_s": reached, "recorded_time_s": recorded or 0.0}
    return blocks


def _record_dead_run(loaded, run_dir: Path, end: _Ending, limits: Limits, wall: float,
                     env: dict | None) -> dict:
    """The record of a child that gave no result: its file marked, summary.json written
    here; returns that summary (or the child's own, when it wrote one)."""
    names = list(loaded.scenario.plant.fmus)
    h5, summary_path = run_dir / "run.h5", run_dir / "summary.json"
    written = _own_record(summary_path)
    if written is not None:
        _not_left_running(run_dir, written["status"], written.get("error"))
        return written
    h5 = recorder.settle_setup_file(h5) or h5  # died during setup: never mark a finished run
    status, error = _dead_run(end, names, limits)
    marked, blocks = _post_mortem(loaded, h5, status, error, wall, env) if h5.exists() else \
        ("no run file", {})
    summary = run_summary(loaded, status, error, h5 if h5.exists() else None, wall,
                          _reached(blocks, end.hb))
    summary["supervisor"] = _supervisor_block(end, names, limits, marked)
    return write_summary(summary_path, summary)


def run_supervised(loaded, out_dir: Path | None = None, progress=None,
                   watchdog_s: float | None = None, *, grace_s: float = DEFAULT_GRACE_S,
                   stop=None, say=None, env: dict | None = None) -> dict:
    """Run one (expanded) scenario in a supervised child; returns its summary.

    Raises `icpwb.cosim.run.runner.RunFailed` like `run_scenario`, also when the child crashed,
    hung (watchdog) or had to be killed after a stop. `progress(t)` is called here, in
    the caller's thread. `stop`: a `StopRequest` (or anything with `is_set()`, and
    optionally `signum` and `count`) for callers outside the main thread; in the main
    thread SIGINT and SIGTERM are handled as stop requests as well. `say(text)` gets the
    controller's progress lines; `env`: extra environment variables for the child.
    """
    sc = loaded.scenario
    checked = preflight(loaded)  # a mistake in the scenario: a ScenarioError, nothing written
    for warning in checked.warnings:
        print(f"icpwb: warning: {sc.name}: {warning}", file=sys.stderr, flush=True)
    limits = Limits(watchdog_default(loaded, watchdog_s), grace_s)
    root = loaded.output_root(out_dir)
    run_dir = root / sc.name
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "summary.json").unlink(missing_ok=True)  # what is there afterwards is from this run
    job = _job(loaded, out_dir=str(root), say=say is not None, warnings=checked.warnings,
               fmu_paths={k: str(v) for k, v in checked.paths.items()})
    own_stop = StopRequest()
    wall0 = time.perf_counter()
    with SignalTrap(own_stop.set):
        child = Child(_run_job, job, env)
        try:
            end = _supervise(child, limits, (own_stop, stop), progress, say)
        finally:
            child.close()
    wall = time.perf_counter() - wall0
    kind = end.outcome[0] if end.outcome else None
    if kind == "ok":
        summary = end.outcome[1]
        if progress is not None and (summary.get("sim_time_s") or 0) > end.last_t:
            _call(progress, summary["sim_time_s"])
        return summary
    if kind == "failed":
        _not_left_running(run_dir, end.outcome[2], (end.outcome[3] or {}).get("error"))
        raise RunFailed(*end.outcome[1:])
    summary = _record_dead_run(loaded, run_dir, end, limits, wall, env)
    if summary["status"] == "complete":
        return summary
    raise RunFailed(f"{sc.name}: {summary['status']}: {summary.get('error')}", summary["status"],
                    summary)


def _post_mortem(loaded, h5: Path, status: str, error: str, wall: float,
                 env: dict | None) -> tuple[str, dict]:
    """Mark and summarise a dead run's file in a short-lived child (with a timeout):
    (how the file was marked, the result blocks it still holds)."""
    child = Child(_post_mortem_job, _job(loaded, h5=str(h5), status=status, error=error, wall=wall),
                  env)
    try:
        deadline = time.monotonic() + POST_MORTEM_TIMEOUT_S
        while not child.messages and not child.exited() and time.monotonic() < deadline:
            child.read(POLL_S)
        timed_out = not child.messages and not child.exited()
        if timed_out:
            child.kill_group()
        child.finish()
        outcome = _take(child, None)
    finally:
        child.close()
    if timed_out:
        return (f"not marked: reading the file took over {POST_MORTEM_TIMEOUT_S:g} s",
                {"summary_error": "the run file could not be read in time"})
    if outcome is not None and outcome[0] == "ok":
        return outcome[1]["marked"], outcome[1]["blocks"]
    if outcome is not None:
        return f"not marked: {outcome[2]}", {"summary_error": outcome[2]}
    return "not marked: the post-mortem process died", {"summary_error": "the run file could not be read"}
