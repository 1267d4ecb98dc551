"""Supervised runs: the simulation runs in a child process; the parent always ends the record.

A foreign FMU can take its host process down (a segfault, `abort()`, `exit()`) or never
return from `fmi2DoStep`. So `run_supervised` runs `cosim.runner.run_scenario` in a fresh
Python process and watches it from here through a heartbeat of four shared float64s
(simulated time of the step in progress, what runs: the FMU's index / -1 controller /
-2 anything else, completed steps, phase: 0 setup, 1 stepping, 2 finishing):

- The child returns its summary (or its RunFailed) through a pipe; then nothing changes.
- A child killed by a signal ends the run `failed`, e.g. ``Crashy: FMU crashed (SIGSEGV)
  in doStep at t=1.50 s``. The parent marks the run file's /status (the file is never
  rewritten: the status dataset's 16 bytes are patched in place when the file cannot be
  reopened, so every flushed sample stays) and writes a strict-JSON summary.json.
- A watchdog: when an FMU call or a controller tick has not returned for `watchdog_s`
  wall seconds (`plant.watchdog_s`, default 60), the child is killed and the run is
  `failed`: ``watchdog: Crashy (doStep) did not return within 60 s at t=0.50 s``.
- SIGINT and SIGTERM (or a `stop` request from another thread) are forwarded to the
  child, which stops cleanly and records `interrupted` itself; a child that has not
  stopped within `grace_s` is killed, and the run is still recorded `interrupted`.
- No orphans: the child is its own session (a terminal's Ctrl-C reaches the parent
  only, which forwards it), asks the kernel to SIGKILL it when the parent dies
  (PR_SET_PDEATHSIG), and its whole process group is killed when supervision ends.

Post-mortem work on a dead child's file (marking it, summarising what it holds) runs in
a second short-lived process with a timeout, so that a damaged file cannot hang us.
"""
from __future__ import annotations

import ctypes
import json
import math
import mmap
import numbers
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HB_TIME, HB_WHAT, HB_STEPS, HB_PHASE = range(4)
HB_CONTROLLER, HB_OTHER = -1.0, -2.0
PHASES = {0: "setup", 1: "stepping", 2: "finishing"}
CALLS = {0: "initialisation", 1: "doStep", 2: "termination"}
CONTROLLER_CALLS = {0: "reset", 1: "tick", 2: "finish"}

DEFAULT_WATCHDOG_S = 60.0
DEFAULT_GRACE_S = 5.0
POST_MORTEM_TIMEOUT_S = 60.0
POLL_S = 0.05
EXIT_INTERRUPTED = 130

_HB_BYTES = 4 * 8
_FRAME = struct.Struct("<I")
_BOOT = ("import pickle, sys; payload = pickle.load(sys.stdin.buffer); "
         "sys.path[:] = payload['sys_path']; "
         "from cosim.supervisor import _child; _child(payload)")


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


# ------------------------------------------------------------------ helpers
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


def watchdog_default(loaded, watchdog_s: float | None = None) -> float:
    """The parameter, else the scenario's plant.watchdog_s, else 60 s."""
    if watchdog_s is not None:
        return float(watchdog_s)
    value = getattr(loaded.scenario.plant, "watchdog_s", None)
    return float(value) if value else DEFAULT_WATCHDOG_S


def scenario_digest(loaded) -> str:
    """sha256 of the resolved scenario (canonical JSON of its raw mapping)."""
    if hasattr(loaded, "digest"):
        return loaded.digest()
    import hashlib

    text = json.dumps(loaded.raw, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def fmu_path(loaded, name: str) -> Path:
    """Where plant.fmus.<name> is (a builtin:<Model> path may build it)."""
    if hasattr(loaded, "fmu_path"):
        return Path(loaded.fmu_path(name))
    from .plant import fmu_path as resolve

    return Path(resolve(loaded, name))


def fmu_sha256s(loaded) -> dict[str, str]:
    from .fmu import sha256

    return {name: sha256(fmu_path(loaded, name)) for name in loaded.scenario.plant.fmus}


def strict(value, found: list[str] | None = None, where: str = ""):
    """JSON-safe copy: non-finite floats become None (their paths go into `found`)."""
    if isinstance(value, dict):
        return {str(k): strict(v, found, f"{where}.{k}" if where else str(k)) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v, found, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, bool) or value is None or isinstance(value, (str, int)):
        return value
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(x):
        if found is not None:
            found.append(where)
        return None
    return int(value) if isinstance(value, numbers.Integral) else x


def write_summary(path: Path, summary: dict) -> dict:
    """summary.json as strict JSON (the runner's writer when it has one)."""
    try:
        from .runner import write_summary as runner_write
    except ImportError:
        runner_write = None
    if runner_write is not None:
        return runner_write(path, summary)
    from .recorder import write_json_atomic

    found: list[str] = []
    clean = strict(summary, found)
    if found:
        clean["non_finite_values"] = found
    write_json_atomic(path, clean)
    return clean


def mark_run_file(path: Path, status: str, error: str | None, extra: dict | None = None) -> str:
    """Record a dead run's end in its file without reopening it for writing; returns how.

    HDF5 refuses to reopen a file whose SWMR writer died (until h5clear), and a reader's
    lock refuses it too. So the bytes of the two fixed-size, contiguous datasets that a
    run file reserves for its end, /run_end (JSON: status, finished, error, ...) and
    /status, are overwritten in place. That touches no metadata: every sample stays."""
    from . import recorder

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
        make = getattr(recorder, "run_end_bytes", None)
        end = {"ended_by": "supervisor", **(extra or {})}
        values["run_end"] = (make(status, error, end) if make else
                             json.dumps({"status": status, "finished": recorder.now(),
                                         "error": error, **end}).encode())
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


# ------------------------------------------------------------------ child side
def _die_with_parent(parent_pid: int) -> None:
    """SIGKILL this process when the parent (thread) that started it goes away."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_PDEATHSIG = 1
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before we could ask
        os._exit(EXIT_INTERRUPTED)


class _Channel:
    """Length-prefixed pickles from the child to the parent."""

    def __init__(self, fd: int):
        self.fd = fd
        self.lock = threading.Lock()

    def send(self, message: tuple) -> None:
        try:
            data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:
            data = pickle.dumps(json.loads(json.dumps(message, default=str)))
        data = _FRAME.pack(len(data)) + data
        with self.lock:
            view = memoryview(data)
            while view:
                n = os.write(self.fd, view)
                view = view[n:]


def _child(payload: dict) -> None:
    """The child process: one run_scenario, its outcome sent back, then os._exit."""
    _die_with_parent(payload["parent_pid"])
    channel = _Channel(payload["result_fd"])
    os.set_inheritable(payload["result_fd"], False)  # not for the FMUs' own children
    code = 0
    try:
        if payload["mode"] == "run":
            _child_run(payload, channel)
        else:
            _child_post_mortem(payload, channel)
    except BaseException as exc:  # noqa: BLE001 - everything goes back to the parent
        code = 1
        try:
            channel.send(("error", type(exc).__name__, f"{type(exc).__name__}: {exc}".splitlines()[0]
                          if str(exc) else type(exc).__name__))
        except Exception:
            pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    os._exit(code)  # no interpreter teardown: FMU libraries may crash on unload


def _child_run(payload: dict, channel: _Channel) -> None:
    import inspect

    import numpy as np

    hb_map = mmap.mmap(payload["hb_fd"], _HB_BYTES)
    os.close(payload["hb_fd"])
    hb = np.frombuffer(hb_map, dtype=np.float64)
    hb[HB_WHAT], hb[HB_PHASE] = HB_OTHER, 0.0

    from .runner import RunFailed, run_scenario
    from .scenario import parse_scenario

    loaded = parse_scenario(payload["raw"], payload["source"], Path(payload["base_dir"]))
    params = inspect.signature(run_scenario).parameters
    kwargs: dict = {}
    if "heartbeat" in params:
        kwargs["heartbeat"] = hb
    else:  # a runner without a heartbeat: completed steps from the progress callback
        h = loaded.scenario.plant.communication_step

        def beat(t: float) -> None:
            hb[HB_TIME], hb[HB_STEPS], hb[HB_PHASE] = t, round(t / h), 1.0

        kwargs["progress"] = beat
    if payload["say"] and "say" in params:
        kwargs["say"] = lambda text: channel.send(("say", str(text)))
    out_dir = Path(payload["out_dir"]) if payload["out_dir"] else None
    try:
        summary = run_scenario(loaded, out_dir, **kwargs)
        channel.send(("ok", summary))
    except RunFailed as exc:
        channel.send(("failed", str(exc), exc.status, exc.summary))


def _child_post_mortem(payload: dict, channel: _Channel) -> None:
    """Mark a dead run's file and summarise what it holds."""
    h5 = Path(payload["h5"])
    marked = mark_run_file(h5, payload["status"], payload["error"],
                           {"wall_time_s": payload["wall"]})
    results: dict = {}
    if h5.exists():
        try:
            results = _summarise_file(payload, h5)
        except Exception as exc:
            results["summary_error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    channel.send(("ok", {"marked": marked, "results": results}))


def _summarise_file(payload: dict, h5: Path) -> dict:
    from .recorder import open_run
    from .scenario import parse_scenario

    loaded = parse_scenario(payload["raw"], payload["source"], Path(payload["base_dir"]))
    sc = loaded.scenario
    wall = payload["wall"]
    with open_run(h5) as f:
        traces = f["traces"] if "traces" in f else {}
        n = min((traces[c].shape[0] for c in traces), default=0)  # channels a block apart
        sim = float(traces["time"][n - 1]) if n else 0.0
        out = {"sim_time_s": sim, "real_time_factor": sim / wall if wall > 0 else None,
               "samples": n}
        try:  # the runner's own blocks, as far as the file allows
            from .metrics import summarise

            refs = json.loads(f.attrs.get("references", "{}"))
            out |= summarise(f, dict(sc.roles), sc.limits, refs, wall)
            out["sim_time_s"] = sim
        except Exception as exc:
            out["summary_error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    return out


# ------------------------------------------------------------------ parent side
class _Child:
    """One child process started with the boot line, its result pipe and heartbeat."""

    def __init__(self, payload: dict, env: dict | None, with_heartbeat: bool):
        self.hb_fd = None
        self.hb_map = None
        if with_heartbeat:
            if hasattr(os, "memfd_create"):
                self.hb_fd = os.memfd_create("icpwb-heartbeat", 0)
            else:
                tmp = tempfile.TemporaryFile()
                self.hb_fd = os.dup(tmp.fileno())
                tmp.close()
            os.ftruncate(self.hb_fd, _HB_BYTES)
            self.hb_map = mmap.mmap(self.hb_fd, _HB_BYTES)
            struct.pack_into("4d", self.hb_map, 0, 0.0, HB_OTHER, 0.0, 0.0)
        r, w = os.pipe()
        self.rfd = r
        os.set_blocking(r, False)
        payload = dict(payload, parent_pid=os.getpid(), result_fd=w, hb_fd=self.hb_fd,
                       sys_path=list(sys.path))
        fds = (w,) + ((self.hb_fd,) if self.hb_fd is not None else ())
        try:
            self.proc = subprocess.Popen([sys.executable, "-c", _BOOT], stdin=subprocess.PIPE,
                                         pass_fds=fds, start_new_session=True,
                                         env=dict(os.environ, **(env or {})))
        finally:
            os.close(w)
        self.pid = self.proc.pid
        self.buffer = b""
        self.messages: list[tuple] = []
        self.eof = False
        try:
            self.proc.stdin.write(pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL))
            self.proc.stdin.close()
        except (BrokenPipeError, OSError):
            pass  # the child died at once: its exit status tells

    def heartbeat(self) -> tuple[float, float, float, float]:
        if self.hb_map is None:
            return (0.0, HB_OTHER, 0.0, 0.0)
        return struct.unpack_from("4d", self.hb_map, 0)

    def read(self, timeout: float) -> None:
        """Wait up to `timeout` for data from the child and parse complete frames."""
        if self.eof:
            time.sleep(timeout)
            return
        ready, _, _ = select.select([self.rfd], [], [], timeout)
        if not ready:
            return
        while True:
            try:
                chunk = os.read(self.rfd, 1 << 16)
            except BlockingIOError:
                break
            if not chunk:
                self.eof = True
                break
            self.buffer += chunk
        while len(self.buffer) >= _FRAME.size:
            (n,) = _FRAME.unpack_from(self.buffer)
            if len(self.buffer) < _FRAME.size + n:
                break
            data = self.buffer[_FRAME.size:_FRAME.size + n]
            self.buffer = self.buffer[_FRAME.size + n:]
            try:
                self.messages.append(pickle.loads(data))
            except Exception as exc:
                self.messages.append(("error", "UnpicklingError", f"bad message from the run: {exc}"))

    def exited(self) -> bool:
        """True once the child has exited (it is not reaped yet: its pid stays ours)."""
        try:
            info = os.waitid(os.P_PID, self.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:
            return True
        return info is not None and info.si_pid == self.pid

    def send_signal(self, signum: int) -> None:
        if not self.exited():
            try:
                os.kill(self.pid, signum)
            except ProcessLookupError:
                pass

    def kill_group(self) -> None:
        """SIGKILL the child's whole process group (it leads its own session)."""
        try:
            os.killpg(self.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def finish(self, drain_s: float = 1.0) -> int:
        """Kill what is left of the group, reap the child, read the rest of the pipe."""
        self.kill_group()
        code = self.proc.wait()
        deadline = time.monotonic() + drain_s
        while not self.eof and time.monotonic() < deadline:
            self.read(0.05)
        return code

    def close(self) -> None:
        if self.proc.returncode is None:
            self.kill_group()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        for fd in (self.rfd, self.hb_fd):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.rfd = self.hb_fd = None
        if self.hb_map is not None:
            self.hb_map.close()
            self.hb_map = None


class _Signals:
    """In the main thread, SIGINT and SIGTERM become stop requests while we supervise."""

    def __init__(self, stop: StopRequest):
        self.stop = stop
        self.previous: dict = {}

    def __enter__(self) -> "_Signals":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    self.previous[sig] = signal.signal(sig, lambda s, f: self.stop.set(s))
                except (ValueError, OSError):
                    pass
        return self

    def __exit__(self, *exc) -> bool:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        return False


def _who(hb, names: list[str]) -> tuple[str, str]:
    """(what was running, which call) from the heartbeat."""
    what, phase = int(hb[HB_WHAT]), int(hb[HB_PHASE])
    if 0 <= what < len(names):
        return names[what], CALLS.get(phase, "a call")
    if what == int(HB_CONTROLLER):
        return "controller", CONTROLLER_CALLS.get(phase, "a call")
    return "", PHASES.get(phase, "unknown phase")


def _death_message(code: int, hb, names: list[str]) -> str:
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


def _watchdog_message(hb, names: list[str], watchdog_s: float) -> str:
    who, call = _who(hb, names)
    return (f"watchdog: {who or 'the run'} ({call}) did not return within {watchdog_s:g} s "
            f"at t={fmt_time(hb[HB_TIME])} s")


def _stop_reason(signum: int) -> str:
    return "interrupted by Ctrl-C" if signum == signal.SIGINT else f"terminated by {signal_name(signum)}"


def run_supervised(loaded, out_dir: Path | None = None, progress=None,
                   watchdog_s: float | None = None, *, grace_s: float = DEFAULT_GRACE_S,
                   stop=None, say=None, env: dict | None = None) -> dict:
    """Run one (expanded) scenario in a supervised child; returns its summary.

    Raises `cosim.runner.RunFailed` like `run_scenario`, also when the child crashed,
    hung (watchdog) or had to be killed after a stop. `progress(t)` is called here, in
    the caller's thread. `stop`: a `StopRequest` (or anything with `is_set()`, and
    optionally `signum` and `count`) for callers outside the main thread; in the main
    thread SIGINT and SIGTERM are handled as stop requests as well. `say(text)` gets the
    controller's progress lines; `env`: extra environment variables for the child.
    """
    from .runner import RunFailed

    sc = loaded.scenario
    names = list(sc.plant.fmus)
    watchdog_s = watchdog_default(loaded, watchdog_s)
    root = (Path(out_dir) if out_dir is not None else loaded.base_dir / sc.output.dir).resolve()
    run_dir = root / sc.name
    run_dir.mkdir(parents=True, exist_ok=True)
    h5_path, summary_path = run_dir / "run.h5", run_dir / "summary.json"
    summary_path.unlink(missing_ok=True)  # what is there afterwards is from this run
    own_stop = StopRequest()
    payload = {"mode": "run", "raw": loaded.raw, "source": loaded.source,
               "base_dir": str(loaded.base_dir), "out_dir": str(root), "say": say is not None}
    wall0 = time.perf_counter()
    child = None
    outcome: tuple | None = None
    reason = None       # why the parent ended the child: 'watchdog' | 'stop'
    stop_signum = None  # the first stop forwarded
    message = None
    hb = (0.0, HB_OTHER, 0.0, 0.0)
    with _Signals(own_stop):
        try:
            child = _Child(payload, env, with_heartbeat=True)
            last_key, last_change = None, time.monotonic()
            last_t = -1.0
            forwarded = 0
            deadline = None
            next_stop_check = 0.0
            while True:
                child.read(POLL_S)
                for msg in child.messages:
                    if msg[0] == "say" and say is not None:
                        say(msg[1])
                    elif msg[0] != "say":
                        outcome = msg
                child.messages.clear()
                hb = child.heartbeat()
                if outcome is not None or child.exited():
                    break
                now = time.monotonic()
                if progress is not None and hb[HB_TIME] > last_t and hb[HB_PHASE] >= 1.0:
                    last_t = hb[HB_TIME]
                    progress(last_t)
                # ---- stop requests: ours (signals) and the caller's
                if now >= next_stop_check:
                    next_stop_check = now + 0.2
                    wanted, signum = 0, None
                    for req in (own_stop, stop):
                        if req is not None and req.is_set():
                            wanted += max(1, getattr(req, "count", 1))
                            signum = signum or getattr(req, "signum", signal.SIGTERM)
                    if wanted > forwarded:
                        if stop_signum is None:
                            stop_signum = signum
                            deadline = now + grace_s
                        forwarded = wanted
                        child.send_signal(signum)
                if deadline is not None and now >= deadline:
                    reason = "stop"
                    who, call = _who(hb, names)
                    message = (f"{_stop_reason(stop_signum)}; the run did not stop within "
                               f"{grace_s:g} s{f' ({who} in {call})' if who else ''} and was "
                               f"killed at t={fmt_time(hb[HB_TIME])} s")
                    child.kill_group()
                    break
                # ---- watchdog: an FMU call or controller tick that does not return
                key = (hb[HB_WHAT], hb[HB_STEPS])
                if key != last_key:
                    last_key, last_change = key, now
                elif hb[HB_WHAT] >= HB_CONTROLLER and now - last_change > watchdog_s:
                    reason = "watchdog"
                    message = _watchdog_message(hb, names, watchdog_s)
                    child.kill_group()
                    break
            code = child.finish()
            for msg in child.messages:
                if msg[0] == "say" and say is not None:
                    say(msg[1])
                elif msg[0] != "say" and outcome is None:
                    outcome = msg
            hb = child.heartbeat()
        finally:
            if child is not None:
                child.close()
    wall = time.perf_counter() - wall0

    if outcome is not None and outcome[0] in ("ok", "failed"):
        if outcome[0] == "ok":
            summary = outcome[1]
            if progress is not None and summary.get("sim_time_s", 0) > last_t:
                progress(summary["sim_time_s"])
            return summary
        raise RunFailed(outcome[1], outcome[2], outcome[3])

    # ---- no result from the child: the parent ends the record
    if reason == "watchdog":
        status, error = "failed", message
    elif reason == "stop" or stop_signum is not None:
        status = "interrupted"
        error = message or f"{_stop_reason(stop_signum)} (the run process ended without a result)"
    elif outcome is not None:  # the child reported an error outside run_scenario
        status, error = "failed", outcome[2]
    else:
        status, error = "failed", _death_message(code, hb, names)
    if summary_path.exists():  # the child wrote its own record before it died: it stands
        try:
            written = json.loads(summary_path.read_text())
        except (OSError, ValueError):
            written = None
        if isinstance(written, dict) and "status" in written:
            if written["status"] == "complete":
                return written
            raise RunFailed(f"{sc.name}: {written['status']}: {written.get('error')}",
                            written["status"], written)
    summary = {"scenario": sc.name, "status": status, "error": error, "seed": sc.seed,
               "scenario_sha256": scenario_digest(loaded),
               "run_file": str(h5_path) if h5_path.exists() else None, "wall_time_s": wall}
    pm = _post_mortem(loaded, h5_path, status, error, wall, env) if h5_path.exists() else {}
    for key, value in (pm.get("results") or {}).items():
        summary.setdefault(key, value)
    summary["constraint_violations"] = summary.get("constraint_violations") or {}
    summary["supervisor"] = {
        "exit": signal_name(-code) if code < 0 else code,
        "ended_by": reason or ("crash" if code < 0 else "exit"),
        "heartbeat": {"time_s": hb[HB_TIME], "running": _who(hb, names)[0] or None,
                      "phase": PHASES.get(int(hb[HB_PHASE])), "steps": int(hb[HB_STEPS])},
        "run_file": pm.get("marked", "no run file"),
        "watchdog_s": watchdog_s,
    }
    summary = write_summary(summary_path, summary)
    raise RunFailed(f"{sc.name}: {status}: {error}", status, summary)


def _post_mortem(loaded, h5: Path, status: str, error: str, wall: float, env) -> dict:
    """Mark and summarise a dead run's file in a short-lived child (with a timeout)."""
    payload = {"mode": "post_mortem", "raw": loaded.raw, "source": loaded.source,
               "base_dir": str(loaded.base_dir), "h5": str(h5), "status": status,
               "error": error, "wall": wall}
    child = _Child(payload, env, with_heartbeat=False)
    try:
        deadline = time.monotonic() + POST_MORTEM_TIMEOUT_S
        while not child.messages and not child.exited() and time.monotonic() < deadline:
            child.read(POLL_S)
        timed_out = not child.messages and not child.exited()
        child.finish()
        if timed_out:
            return {"marked": f"not marked: reading the file took over {POST_MORTEM_TIMEOUT_S:g} s",
                    "results": {"summary_error": "the run file could not be read in time"}}
        for msg in child.messages:
            if msg[0] == "ok":
                return msg[1]
            if msg[0] == "error":
                return {"marked": f"not marked: {msg[2]}", "results": {"summary_error": msg[2]}}
        return {"marked": "not marked: the post-mortem process died",
                "results": {"summary_error": "the run file could not be read"}}
    finally:
        child.close()
