"""Batches: expand scenario sweeps into runs and execute them, one process per run.

FMUs are not thread-safe and carry native state, so every run gets a fresh process:
locally a process pool with one task per child, or Dask distributed workers for users
who outgrow one machine. A run whose summary says 'complete' (and whose file agrees)
is skipped on a re-run; anything else (failed, interrupted, killed) is redone.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from .recorder import run_status
from .scenario import load_scenario


@dataclass(frozen=True)
class RunItem:
    name: str
    scenario_file: str
    raw: dict
    base_dir: str
    out_dir: str
    source: str


@dataclass
class RunResult:
    name: str
    status: str  # complete | failed | interrupted | skipped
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
            out = Path(out_dir) if out_dir else run.base_dir / run.scenario.output.dir
            items.append(RunItem(name, str(path), run.raw, str(run.base_dir), str(out), run.source))
    return items


def is_complete(item: RunItem) -> bool:
    run_dir = Path(item.out_dir) / item.name
    summary = run_dir / "summary.json"
    try:
        status = json.loads(summary.read_text()).get("status")
    except (OSError, ValueError):
        return False
    return status == "complete" and run_status(run_dir / "run.h5") == "complete"


def execute(item: RunItem) -> RunResult:
    """Run one item in this process (the body of every worker)."""
    from .runner import RunFailed, run_scenario
    from .scenario import ScenarioError, parse_scenario

    os.environ["ICPWB_QUIET"] = "1"  # per-iteration lines of parallel runs would interleave
    try:
        loaded = parse_scenario(item.raw, item.source, Path(item.base_dir))
        summary = run_scenario(loaded, Path(item.out_dir))
        return RunResult(item.name, "complete", summary)
    except RunFailed as exc:
        return RunResult(item.name, exc.status, exc.summary, str(exc))
    except (ScenarioError, OSError, ValueError) as exc:
        return RunResult(item.name, "failed", {}, str(exc).splitlines()[0])


def run_batch(items: list[RunItem], jobs: int = 1, executor: str = "local",
              address: str | None = None, on_result=None) -> list[RunResult]:
    """Run every item not already complete; results in the order of `items`."""
    results: dict[str, RunResult] = {}
    todo = []
    for item in items:
        if is_complete(item):
            summary = json.loads((Path(item.out_dir) / item.name / "summary.json").read_text())
            results[item.name] = RunResult(item.name, "skipped", summary)
            if on_result:
                on_result(results[item.name])
        else:
            todo.append(item)
    if executor == "local":
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=ctx,
                                 max_tasks_per_child=1) as pool:
            futures = {pool.submit(execute, item): item for item in todo}
            for fut in as_completed(futures):
                res = _collect(fut, futures[fut])
                results[res.name] = res
                if on_result:
                    on_result(res)
    elif executor == "dask":
        from distributed import Client, as_completed as dask_completed

        if not address:
            raise ValueError("--executor dask needs --address tcp://scheduler:8786")
        with Client(address) as client:
            # pure=False: a rerun must run again; retries=0: a failure is a result.
            futures = {client.submit(execute, item, pure=False, key=f"icpwb-{item.name}"): item
                       for item in todo}
            for fut in dask_completed(list(futures)):
                res = _collect(fut, futures[fut])
                results[res.name] = res
                if on_result:
                    on_result(res)
    else:
        raise ValueError(f"unknown executor '{executor}' (local or dask)")
    return [results[item.name] for item in items]


def _collect(fut, item: RunItem) -> RunResult:
    try:
        return fut.result()
    except Exception as exc:  # the worker process died (e.g. SIGKILL, segfault)
        return RunResult(item.name, "failed", {}, f"worker died: {type(exc).__name__}: {exc}"
                         .splitlines()[0])
