"""HDF5 run files: traces buffered in memory, written in blocks, readable while running.

Layout of one run file:
    /                  attributes: scenario (YAML), seed, versions, fmu_sha256, git_revision,
                       started, finished, status (complete | failed | interrupted), error
    /traces/<channel>  float64, chunked, resizable, attribute 'unit'; '/traces/time' [s]
    /controller/<ch>   the same at the controller period (measurements, actuators, timing)
    /beats, /learning  groups that the tracking and learning layers fill
    /status            a one-element string dataset: 'running' until the file is finalised

The file is written in SWMR mode, so it can be read while the run goes on and after a
SIGKILL (open it with ``h5py.File(path, "r", swmr=True)``, as `open_run` does). Each
channel is its own dataset and blocks are appended channel by channel, so a reader of a
live or killed file may find channels one block apart: use their common length. Root
attributes cannot change in SWMR mode: the final status goes into /status at once and
into the attributes when the file is closed and reopened at the end.
"""
from __future__ import annotations

import datetime as _dt
import gc
import json
import os
import resource
import shutil
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np


def now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def open_run(path: Path | str) -> h5py.File:
    """Open a run file for reading, whether finished, still running, or killed."""
    try:
        return h5py.File(path, "r")
    except OSError:
        return h5py.File(path, "r", swmr=True)


def run_status(path: Path | str) -> str:
    """'complete', 'failed', 'interrupted', 'running' (or killed), or 'missing'."""
    path = Path(path)
    if not path.exists():
        return "missing"
    try:
        with open_run(path) as f:
            return f["status"][0].decode() if isinstance(f["status"][0], bytes) else str(f["status"][0])
    except Exception:
        return "unreadable"


class OutputError(OSError):
    """The run file cannot be written (disk full, file too large, I/O error).

    `clean` is True when the write was refused beforehand (the file is intact and can
    still take its final status), False when HDF5 itself failed to write.
    """

    def __init__(self, message: str, clean: bool = False):
        super().__init__(message)
        self.clean = clean

    def __str__(self) -> str:
        return self.args[0]


def _output_error(exc: Exception, path) -> OutputError:
    text = str(exc)
    for marker in ("error message = '", "errno = "):
        if marker in text:
            reason = text.split(marker, 1)[1].split("'", 1)[0].split(",", 1)[0]
            break
    else:
        reason = text.splitlines()[0] if text else type(exc).__name__
    return OutputError(f"output: cannot write {path} ({reason})", clean=False)


MARGIN_BYTES = 256 * 1024  # kept free for metadata, the final status and summary.json


def room_left(path: Path) -> float:
    """Bytes this file may still grow by: free disk space, or the file-size limit if lower."""
    free = shutil.disk_usage(path.parent).free
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY:
        try:
            free = min(free, limit - path.stat().st_size)
        except OSError:
            pass
    return float(free)


class Stream:
    """A set of float64 channels sharing one time base, buffered and appended in blocks."""

    def __init__(self, group: h5py.Group, channels: Sequence[tuple[str, str]], block_rows: int,
                 recorder: "Recorder | None" = None):
        self.recorder = recorder
        self.names = [c for c, _ in channels]
        self.block = np.empty((block_rows, len(channels)))
        self.rows = 0
        self.datasets = []
        for name, unit in channels:
            ds = group.create_dataset(name, shape=(0,), maxshape=(None,), dtype="f8",
                                      chunks=(max(256, min(block_rows, 1 << 14)),))
            ds.attrs["unit"] = unit
            self.datasets.append(ds)

    def row(self) -> np.ndarray:
        """The next row to fill in place; call `commit` once it is filled."""
        return self.block[self.rows]

    def commit(self) -> bool:
        """Count the filled row; True when the block is full and should be written."""
        self.rows += 1
        return self.rows == len(self.block)

    def write(self) -> None:
        if not self.rows:
            return
        data = self.block[: self.rows]
        if self.recorder is not None:
            self.recorder.ensure_room(data.nbytes)
        try:
            for j, ds in enumerate(self.datasets):
                n = ds.shape[0]
                ds.resize((n + self.rows,))
                ds[n:] = data[:, j]
                ds.flush()
        except (OSError, RuntimeError) as exc:  # h5py reports a failed write as either
            raise _output_error(exc, ds.file.filename) from None
        self.rows = 0


class Recorder:
    """One run file. Create it, add streams, then `start()` (enters SWMR), write, `close`."""

    def __init__(self, path: Path, attrs: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.partial_error: str | None = None
        self.broken = False  # HDF5 failed a write: the file must not be written again
        self.file = h5py.File(self.path, "w", libver="latest")
        for key, value in attrs.items():
            self.file.attrs[key] = value if not isinstance(value, (dict, list)) else json.dumps(value)
        self.file.attrs["status"] = "running"
        self.file.attrs["started"] = now()
        self.status = self.file.create_dataset("status", data=np.array([b"running"], dtype="S16"))
        for group in ("traces", "controller", "beats", "learning"):
            self.file.require_group(group)
        self.streams: dict[str, Stream] = {}

    def stream(self, group: str, channels: Sequence[tuple[str, str]], block_rows: int) -> Stream:
        s = Stream(self.file[group], channels, block_rows, self)
        self.streams[group] = s
        return s

    def start(self) -> None:
        """Enter SWMR mode: from here on readers may open the file while it grows."""
        self.file.swmr_mode = True
        self.file.flush()

    def ensure_room(self, nbytes: int) -> None:
        """Refuse a block that would leave less than the margin: HDF5 does not survive a
        failed write well, so a full disk is detected before it happens."""
        left = room_left(self.path)
        if left < 2 * nbytes + MARGIN_BYTES:
            raise OutputError(f"output: no space left for {self.path} ({left / 1e3:.0f} kB free, "
                              f"{(2 * nbytes + MARGIN_BYTES) / 1e3:.0f} kB needed for the next block)", clean=True)

    def flush(self) -> None:
        for s in self.streams.values():
            s.write()
        try:
            self.file.flush()
        except (OSError, RuntimeError) as exc:
            raise _output_error(exc, self.path) from None

    def close(self, status: str, error: str | None = None, extra_attrs: dict | None = None) -> None:
        """Write what is buffered, mark the status, and finalise the attributes."""
        broken = False
        try:
            self.flush()
        except OutputError as exc:  # the disk is full: keep what is already on disk
            self.partial_error, broken = str(exc), not exc.clean
        except Exception as exc:
            self.partial_error, broken = f"{type(exc).__name__}: {exc}", True
        if not broken:
            try:
                self.status[0] = status.encode()
                self.file.flush()
            except Exception as exc:
                self.partial_error, broken = self.partial_error or f"{type(exc).__name__}: {exc}", True
        # Drop every handle before closing: after a failed write HDF5 cannot flush them,
        # and handles left to the garbage collector would be released into a broken file.
        for st in self.streams.values():
            st.datasets = []
        self.streams = {}
        self.status = None
        try:
            self.file.close()
        except Exception:
            pass
        self.file = None
        gc.collect()
        self.broken = broken
        if broken:
            return  # HDF5 cannot write this file any more; summary.json carries the status
        try:
            with h5py.File(self.path, "r+") as f:
                f.attrs["status"] = status
                f.attrs["finished"] = now()
                if error:
                    f.attrs["error"] = error
                for key, value in (extra_attrs or {}).items():
                    f.attrs[key] = value if not isinstance(value, (dict, list)) else json.dumps(value)
        except Exception as exc:
            self.partial_error = self.partial_error or f"{type(exc).__name__}: {exc}"


def write_beats(path: Path, table: dict[str, np.ndarray]) -> None:
    """Store a per-beat table under /beats of a finished run file."""
    with h5py.File(path, "r+") as f:
        g = f.require_group("beats")
        for name, values in table.items():
            if name in g:
                del g[name]
            g.create_dataset(name, data=np.asarray(values, dtype="f8"))


def write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False, default=float) + "\n")
    os.replace(tmp, path)
