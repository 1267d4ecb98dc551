"""Shared helper of the example scripts: open a run file robustly and read traces from it.

Uses only h5py and numpy (no project imports), so the scripts work on a machine that has
the run files but not the workbench. A run file may be complete, still being written
(SWMR) or left behind by a killed run: plain read mode raises OSError for the last two,
SWMR read mode opens them.
"""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np


def open_run(path: str | Path) -> h5py.File:
    """Open a run file read-only, whether finished, still running, or killed."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such run file")
    try:
        return h5py.File(path, "r")
    except OSError:
        return h5py.File(path, "r", swmr=True)


def _text(value: object) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def run_status(f: h5py.File) -> str:
    """complete | failed | interrupted | running (also a killed run's last word)."""
    if "status" in f and len(f["status"]):
        return _text(f["status"][0])
    return _text(f.attrs.get("status", "unknown"))


def run_seed(f: h5py.File) -> int | None:
    seed = f.attrs.get("seed")
    return None if seed is None else int(seed)


def channels(f: h5py.File, group: str = "traces") -> list[str]:
    """Recorded channels of a group, without its time base."""
    return [name for name in f[group] if name != "time"] if group in f else []


def read_trace(f: h5py.File, name: str, group: str = "traces") -> tuple[np.ndarray, np.ndarray, str]:
    """(time, values, unit) of one channel, cut to the length that time and values share
    (a file being written may have one more block in some datasets than in others)."""
    g = f[group]
    if name not in g:
        raise KeyError(f"no channel '{name}' in /{group}; recorded: {', '.join(channels(f, group))}")
    t_ds, y_ds = g["time"], g[name]
    n = min(t_ds.shape[0], y_ds.shape[0])
    return t_ds[:n], y_ds[:n], _text(y_ds.attrs.get("unit", ""))
