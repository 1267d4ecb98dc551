"""Batches: expand scenario sweeps into runs and execute them, each one supervised.

Every run executes in its own child process watched by `icpwb.cosim.run.supervisor.run_supervised`,
so a run whose FMU segfaults, aborts or hangs fails alone and the batch goes on.
Locally, `jobs` threads of this process each supervise one run at a time; on Dask, each
task supervises its run in a grandchild of the worker (so a crash takes neither the
worker nor the batch with it). `--executor dask` without an address starts a local
cluster of `jobs` single-threaded workers.

Ctrl-C or SIGTERM cancels the queued runs ('cancelled') and stops the running ones: the
signal is forwarded, a run that does not stop within the grace period is killed, and all
of them are recorded 'interrupted'; `run_batch` then returns, within seconds.

A run is skipped on a re-run only if its summary and its file both say 'complete' and
the file records the same resolved scenario (the sha256 of its canonical JSON) and the
same FMU files (their sha256) as the run would use now; anything else is redone.
`force=True` reruns complete runs too.

Each output folder gets a batch index, rewritten atomically as runs end (paced in large
batches, see `BatchIndex`; a stopped batch keeps the rows of its ended runs): `batch.csv`, one row per run with one column
per swept key (named after the key; empty for a run without it), then INDEX_COLUMNS
(`icpwb report BATCH_DIR` reads it), and `batch.json`, the same rows with typed values.
The metrics come from each run's summary.json; a metric a run does not have is empty.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import queue
import signal
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from icpwb.cosim.results.recorder import open_run, run_status
from icpwb.cosim.results.report import BATCH_COLUMNS as INDEX_COLUMNS
from icpwb.cosim.config.scenario import load_scenario
from .stopping import SignalTrap
from .supervisor import DEFAULT_GRACE_S, POST_MORTEM_TIMEOUT_S, StopRequest, fmu_sha256s


@dataclass(frozen=True)
class RunItem:
    name: str
    scenario_file: str
    raw: dict
    base_dir: str
    out_dir: str
    source: str
    duration: float = 0.0  # simulated seconds
    sweep: dict = field(default_factory=dict)  # swept key -> value (empty outside a sweep)


@dataclass
class RunResult:
    name: str
    status: str  # complete | failed | interrupted | cancelled | skipped
    summary: dict
    error: str | None = None


def plan(paths: list[Path], out_dir: Path | None) -> list[RunItem]:
    """All runs of the given scenario files, sweeps expanded; names must be unique."""
    items: list[RunItem] = []
    seen: dict[str, str] = {}
    for path in paths:
        loaded = load_scenario(path)
        for name, run in loaded.expand():
            if name in seen:
                raise ValueError(f"run name '{name}' comes from both {seen[name]} and {path}")
            seen[name] = str(path)
            out = run.output_root(out_dir)
            items.append(RunItem(name, str(path), run.raw, str(run.base_dir), str(out), run.source,
                                 float(run.scenario.duration), dict(run.sweep)))
    return items


def _loaded(item: RunItem):
    from icpwb.cosim.config.scenario import parse_scenario

    loaded = parse_scenario(item.raw, item.source, Path(item.base_dir))
    loaded.sweep = dict(item.sweep)
    return loaded


def recorded(item: RunItem) -> dict | None:
    """The summary of a complete run of exactly this item (same resolved scenario, same
    FMU files), or None: then the item has to run (again)."""
    run_dir = Path(item.out_dir) / item.name
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("status") != "complete":
        return None
    h5 = run_dir / "run.h5"
    if run_status(h5) != "complete":
        return None
    try:
        loaded = _loaded(item)
        with open_run(h5) as f:
            file_digest = f.attrs.get("scenario_sha256")
            file_fmus = json.loads(f.attrs.get("fmu_sha256", "null"))
        digest = loaded.digest()
        if file_digest != digest or summary.get("scenario_sha256", digest) != digest:
            return None
        if file_fmus != fmu_sha256s(loaded):
            return None
    except Exception:  # unreadable file, missing FMU, invalid scenario: run it and see
        return None
    return summary


def _result(item: RunItem, stop=None, watchdog_s: float | None = None,
            grace_s: float = DEFAULT_GRACE_S, progress=None) -> RunResult:
    """Run one item under supervision, in this thread; `progress(t)`: its simulated time."""
    from .runner import RunFailed
    from icpwb.cosim.config.scenario import ScenarioError
    from .supervisor import run_supervised

    try:
        loaded = _loaded(item)
        summary = run_supervised(loaded, Path(item.out_dir), progress=progress,
                                 watchdog_s=watchdog_s, grace_s=grace_s, stop=stop)
        return RunResult(item.name, "complete", summary)
    except RunFailed as exc:  # the error without the "<name>: <status>: " of the exception
        return RunResult(item.name, exc.status, exc.summary,
                         (exc.summary or {}).get("error") or str(exc))
    except (ScenarioError, OSError, ValueError) as exc:
        return RunResult(item.name, "failed", {}, str(exc).splitlines()[0] if str(exc) else
                         type(exc).__name__)


class _DaskStop:
    """A batch's stop request as seen by a Dask task: a distributed Variable holding
    [signum, count], looked up at most every half second."""

    def __init__(self, name: str):
        from distributed import Variable

        self.var = Variable(name)
        self.signum, self.count, self.next = signal.SIGTERM, 0, 0.0

    def is_set(self) -> bool:
        now = time.monotonic()
        if not self.count and now >= self.next:
            self.next = now + 0.5
            try:
                value = self.var.get(timeout=5)
            except Exception:
                value = None
            if value and value[1]:
                self.signum, self.count = int(value[0]), int(value[1])
        return self.count > 0


def execute(item: RunItem, stop_name: str | None = None, watchdog_s: float | None = None,
            grace_s: float = DEFAULT_GRACE_S) -> RunResult:
    """The body of a Dask task: one supervised run (its simulation in a grandchild of
    the worker). `stop_name`: the batch's stop Variable."""
    stop = _DaskStop(stop_name) if stop_name else None
    if stop is not None and stop.is_set():
        return RunResult(item.name, "cancelled", {}, "cancelled before it started")
    return _result(item, stop, watchdog_s, grace_s)


def run_batch(items: list[RunItem], jobs: int = 1, executor: str = "local",
              address: str | None = None, on_result=None, *, stop: StopRequest | None = None,
              watchdog_s: float | None = None, grace_s: float = DEFAULT_GRACE_S,
              force: bool = False, progress: Callable[[float], None] | None = None,
              index: bool = True) -> list[RunResult]:
    """Run every item not already complete (`force`: every item); results in the order
    of `items`.

    `on_result(result)` is called in the calling thread as each run ends, `progress(s)`
    with the simulated seconds done over the whole batch (see `BatchProgress`), also
    while runs run (local executor; Dask's runs count when they end). Ctrl-C and
    SIGTERM (in the main thread) or `stop` end the batch early: queued runs are
    'cancelled', running ones 'interrupted'. `watchdog_s` overrides the scenarios'
    plant.watchdog_s; `grace_s` is how long a stopped run may take to stop cleanly.
    `index`: keep batch.csv and batch.json in each output folder."""
    if executor not in ("local", "dask"):
        raise ValueError(f"unknown executor '{executor}' (local or dask)")
    stop = stop or StopRequest()
    results: dict[str, RunResult] = {}
    sim = BatchProgress(items)
    indexes = _indexes(items) if index else []

    def emit(res: RunResult) -> None:
        results[res.name] = res
        sim.finished(res)
        for idx in indexes:
            idx.add(res)
        if on_result:
            on_result(res)
        sim.report(progress)

    def tick() -> None:  # from the executor's loop in this thread, every 0.1 s
        sim.report(progress)
        for idx in indexes:
            idx.tick()

    try:
        with SignalTrap(stop.set):
            todo = []
            for item in items:
                if stop.is_set():
                    break
                summary = None if force else recorded(item)
                if summary is not None:
                    emit(RunResult(item.name, "skipped", summary))
                else:
                    todo.append(item)
            if todo and not stop.is_set():
                if executor == "local":
                    _run_local(todo, max(1, jobs), stop, emit, watchdog_s, grace_s, tick,
                               sim.running)
                else:
                    _run_dask(todo, max(1, jobs), address, stop, emit, watchdog_s, grace_s, tick)
        for item in items:
            if item.name not in results:
                emit(RunResult(item.name, "cancelled", {}, "cancelled before it started"))
    finally:  # also when a callback raised: the index keeps what ended
        for idx in indexes:
            idx.flush()
    return [results[item.name] for item in items]


# Results whose run has nothing left to simulate; the others count the time they reached.
DONE = ("complete", "skipped", "failed")


class BatchProgress:
    """Simulated seconds done over a batch: a run that ended complete, skipped or
    failed counts its whole duration (nothing is left to simulate), an interrupted one
    the time it reached, a running one its latest progress, a cancelled one nothing.
    Runs report from their threads (`running(name)`); `report` is for one thread."""

    def __init__(self, items: list[RunItem]):
        self.duration = {item.name: item.duration for item in items}
        self.total = sum(self.duration.values())
        self.live: dict[str, float] = {}
        self.done: dict[str, float] = {}
        self.lock = threading.Lock()
        self.last: float | None = None

    def running(self, name: str) -> Callable[[float], None]:
        def update(t: float) -> None:
            with self.lock:
                if name not in self.done:
                    self.live[name] = min(float(t), self.duration.get(name, float(t)))
        return update

    def finished(self, res: RunResult) -> None:
        full = self.duration.get(res.name, 0.0)
        reached = _float(res.summary.get("sim_time_s")) if res.summary else None
        with self.lock:
            self.live.pop(res.name, None)
            self.done[res.name] = full if res.status in DONE else min(full, reached or 0.0)

    def seconds(self) -> float:
        with self.lock:
            return sum(self.done.values()) + sum(self.live.values())

    def report(self, progress: Callable[[float], None] | None) -> None:
        if progress is None:
            return
        now = self.seconds()
        if now != self.last:
            self.last = now
            progress(now)


def _float(value) -> float | None:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


# -- the batch index -------------------------------------------------------------------

def stop_reason(item: RunItem, summary: dict, status: str) -> str | None:
    """Why a run ended: for a run that did not complete, its error; for a complete one the
    summary's own stop_reason (duration, controller_finished, fmu_terminated), else
    'duration' or 'controller finished' from its simulated time."""
    if status != "complete":
        return summary.get("error") or status
    if summary.get("stop_reason"):
        return str(summary["stop_reason"])
    sim = _float(summary.get("sim_time_s"))
    step = _float(((item.raw.get("plant") or {}).get("communication_step"))) or 1e-3
    if sim is not None and sim < item.duration - 1.5 * step:
        return "controller finished"
    return "duration"


def index_row(item: RunItem, res: RunResult) -> dict[str, Any]:
    """One run's row of the batch index (typed values; None: the run has no such value)."""
    s = dict(res.summary or {})
    if res.error and not s.get("error"):  # refused before it ran: no summary of its own
        s["error"] = res.error
    icp, tracking = s.get("icp") or {}, s.get("tracking") or {}
    status = s.get("status", "complete") if res.status == "skipped" else res.status
    counts = [v for v in (s.get("constraint_violations") or {}).values()
              if isinstance(v, (int, float)) and not isinstance(v, bool)]
    run_file = s.get("run_file")
    if not run_file and (Path(item.out_dir) / item.name / "run.h5").exists():
        run_file = str(Path(item.out_dir) / item.name / "run.h5")
    row = {"label": item.name, "status": status, "stop_reason": stop_reason(item, s, status),
           "icp_mean_mmHg": icp.get("beat_mean_mmHg", icp.get("mean_mmHg")),
           "icp_p2p_mmHg": icp.get("beat_p2p_mmHg"),
           "amplification": icp.get("amplification"),
           "max_mean_increase_pct": icp.get("max_mean_increase_pct"),
           "nrmse_pct": tracking.get("nrmse_pct"),
           "violations": sum(counts) if counts else None,
           "realtime_factor": s.get("real_time_factor"),
           "run_file": str(Path(run_file).resolve()) if run_file else None}
    return row


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, (dict, list)):
        return json.dumps(value, sort_keys=True)
    return str(value)


def _write_atomic(path: Path, text: str) -> None:
    """Write through a temporary file in the same folder: readers see old or new, whole."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class BatchIndex:
    """batch.csv and batch.json of one output folder: a row per run of `items` that has
    ended, in the order of `items`. Rewritten when a row is added, unless the last
    rewrite is more recent than ten times what it took (at most 5 s): then by a later
    `tick` or by `flush`. A small index is rewritten at each run's end; a burst of
    thousands of skipped or cancelled rows costs a few rewrites."""

    MAX_WAIT_S = 5.0

    def __init__(self, folder: Path, items: list[RunItem]):
        self.folder = Path(folder)
        self.items = {item.name: item for item in items}
        self.swept = list(dict.fromkeys(key for item in items for key in item.sweep))
        self.rows: dict[str, dict] = {}
        self.written, self.wait, self.dirty = -math.inf, 0.0, False

    def add(self, res: RunResult) -> None:
        item = self.items.get(res.name)
        if item is None:
            return
        self.rows[res.name] = {**{k: item.sweep.get(k) for k in self.swept}, **index_row(item, res)}
        self.dirty = True
        self.tick()

    def tick(self) -> None:
        """Rewrite the files if rows are waiting and the last rewrite is old enough."""
        if self.dirty and time.monotonic() - self.written >= self.wait:
            self.write()

    def flush(self) -> None:
        if self.dirty:
            self.write()

    def write(self) -> None:
        t0 = time.monotonic()
        rows = [self.rows[name] for name in self.items if name in self.rows]
        columns = [*self.swept, *INDEX_COLUMNS]
        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows([[_cell(row[c]) for c in columns] for row in rows])
        self.folder.mkdir(parents=True, exist_ok=True)
        _write_atomic(self.folder / "batch.csv", text.getvalue())
        doc = {"swept": self.swept, "columns": columns, "planned": len(self.items),
               "runs": [{c: (None if _cell(row[c]) == "" else row[c]) for c in columns} for row in rows]}
        _write_atomic(self.folder / "batch.json", json.dumps(doc, indent=1, default=str) + "\n")
        now = time.monotonic()
        self.written, self.dirty = now, False
        self.wait = min(self.MAX_WAIT_S, 10.0 * (now - t0))


def _indexes(items: list[RunItem]) -> list[BatchIndex]:
    """One index per output folder, over the items that write there."""
    folders = dict.fromkeys(str(Path(i.out_dir).resolve()) for i in items)
    return [BatchIndex(Path(f), [i for i in items if str(Path(i.out_dir).resolve()) == f])
            for f in folders]


def _run_local(todo, jobs, stop, emit, watchdog_s, grace_s, tick=None, running=None) -> None:
    work: queue.Queue = queue.Queue()
    for item in todo:
        work.put(item)
    done: queue.Queue = queue.Queue()

    def worker() -> None:
        while not stop.is_set():
            try:
                item = work.get_nowait()
            except queue.Empty:
                return
            try:
                done.put(_result(item, stop, watchdog_s, grace_s,
                                 running(item.name) if running else None))
            except BaseException as exc:  # a bug here must not lose the run's result
                done.put(RunResult(item.name, "failed", {}, f"batch: {type(exc).__name__}: {exc}"
                                   .splitlines()[0]))

    threads = [threading.Thread(target=worker, name=f"icpwb-batch-{i}", daemon=True)
               for i in range(min(jobs, len(todo)))]
    for t in threads:
        t.start()
    try:
        # The main thread only waits with timeouts, so that signal handlers run at once.
        while any(t.is_alive() for t in threads) or not done.empty():
            try:
                emit(done.get(timeout=0.1))
            except queue.Empty:
                if tick is not None:
                    tick()
    except BaseException:  # e.g. on_result raised: stop the runs, leave none running
        stop.set(signal.SIGTERM)
        for t in threads:
            t.join(grace_s + POST_MORTEM_TIMEOUT_S + 15.0)
        raise


def _run_dask(todo, jobs, address, stop, emit, watchdog_s, grace_s, tick=None) -> None:
    from distributed import Client, LocalCluster, Variable

    cluster = None
    if not address:
        # The runs are processes of their own: thread workers in this process suffice.
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=False,
                               dashboard_address=None)
        address = cluster.scheduler_address
    try:
        with Client(address) as client:
            name = f"icpwb-stop-{uuid.uuid4().hex}"
            var = Variable(name, client=client)
            var.set([0, 0])
            try:
                # pure=False: a rerun must run again; a failure is a result, not retried.
                futures = {client.submit(execute, item, name, watchdog_s, grace_s, pure=False,
                                         key=f"icpwb-{item.name}-{uuid.uuid4().hex[:8]}"): item
                           for item in todo}
                pending = set(futures)
                told, deadline = 0, None
                while pending:
                    for fut in [f for f in pending if f.done()]:
                        pending.discard(fut)
                        emit(_collect(fut, futures[fut]))
                    if stop.is_set() and stop.count > told:
                        told = stop.count
                        var.set([int(stop.signum), told])
                        # running tasks stop (forward, grace, kill), queued ones return at once
                        deadline = deadline or time.monotonic() + grace_s + 90.0
                    if deadline is not None and time.monotonic() > deadline:
                        client.cancel(list(pending))
                        for fut in pending:
                            item = futures[fut]
                            emit(RunResult(item.name, "interrupted", {},
                                           "the Dask task did not end after the stop"))
                        pending.clear()
                    if tick is not None:
                        tick()
                    time.sleep(0.1)
            except BaseException:  # e.g. on_result raised: the running tasks must stop too
                try:
                    var.set([int(signal.SIGTERM), max(1, stop.count + 1)])
                except Exception:
                    pass
                raise
            else:
                try:
                    var.delete()
                except Exception:
                    pass
    finally:
        if cluster is not None:
            cluster.close()


def _collect(fut, item: RunItem) -> RunResult:
    try:
        return fut.result()
    except Exception as exc:  # the worker process died (e.g. SIGKILL) or the task was lost
        return RunResult(item.name, "failed", {}, f"worker died: {type(exc).__name__}: {exc}"
                         .splitlines()[0])
