"""HDF5 run files: traces buffered in memory, written in blocks, readable while running.

Layout of one run file:
    /                  attributes: scenario (YAML), seed, versions, fmu_sha256, git_revision,
                       started (fixed when the file is created)
    /status            S16, one element: 'running', then complete | failed | interrupted
    /run_end           S4096, one element: JSON {status, finished, error, wall_time_s, ...},
                       empty until the run ends
    /traces/<channel>  float64, chunked, resizable, attribute 'unit'; '/traces/time' [s]
    /controller/<ch>   the same at the controller period (measurements, actuators, timing)
    /beats, /learning  tables that the runner and the controllers declare (`Recorder.table`)

The file is written in SWMR mode, so it can be read while the run goes on and after a
SIGKILL (open it with `open_run`). Root attributes cannot change in SWMR mode, and the
file is never reopened (a reader's lock would refuse it): everything a run learns late
goes into datasets created before `start()`. `run_info(f)` merges them for readers.
Each channel is its own dataset and blocks are appended channel by channel, so a reader
of a live or killed file may find channels one block apart: use their common length.
"""
from __future__ import annotations

import datetime as _dt
import errno
import functools
import gc
import json
import math
import os
import resource
import shutil
import time
import zlib
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np
from h5py import h5s

from icpwb.errors import OutputError

RUN_END_BYTES = 4096  # room for the /run_end JSON; a longer error is cut to fit


def now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


# ------------------------------------------------------------------------------ reading
class RunFileError(OutputError, ValueError):
    """Not a readable run file: truncated, not HDF5, or not written by the workbench."""


def _superblock(path) -> tuple[int, int, int] | None:
    """(bytes the HDF5 superblock says the file has, bytes it has, its consistency
    flags), or None without an HDF5 signature. Reads a few bytes, so it never hangs."""
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        at = 0
        while at + 8 <= size:  # HDF5 looks for its signature at 0, 512, 1024, 2048, ...
            fh.seek(at)
            if fh.read(8) == b"\x89HDF\r\n\x1a\n":
                head = fh.read(48)
                break
            at = 512 if at == 0 else 2 * at
        else:
            return None
    if len(head) < 48:  # cut inside the superblock
        return at + 56, size, 0
    if head[0] >= 2:  # superblock version 2, 3: offsets from byte 4
        width, flags, first = head[1], head[3], 4
    else:  # versions 0, 1
        width, flags, first = head[5], head[12], 16 + 4 * (head[0] == 1)
    base, _, eof = (int.from_bytes(head[first + i * width:first + (i + 1) * width], "little")
                    for i in range(3))
    return base + eof, size, flags


def check_bytes(path) -> None:
    """Raise RunFileError if `path` is not HDF5 or shorter than its superblock says; an
    empty file raises OSError (a run file is empty only while it is being created)."""
    if os.path.getsize(path) == 0:
        raise OSError(f"{path}: empty file (a run file being created, or none)")
    for _ in range(10):
        sb = _superblock(path)
        if sb is None:
            raise RunFileError(f"{path}: not a workbench run file (not HDF5)")
        need, size, flags = sb
        if size >= need or not flags & 4:  # complete, or no SWMR writer to finish it
            break
        time.sleep(0.05)  # a live writer may write the superblock before the data
    if size < need:
        raise RunFileError(f"{path}: truncated run file ({size} of {need} bytes)")


def open_run(path: Path | str) -> h5py.File:
    """Open a run file for reading, whether finished, still running, or killed.

    A truncated or foreign file raises RunFileError at once. OSError means HDF5 cannot
    open it: corrupt, or a run file being created (try again shortly)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such run file")
    try:
        f = h5py.File(path, "r")  # HDF5 checks truncation itself in this mode...
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES):  # locked by a writer, or no permission
            raise
        check_bytes(path)  # ...but not in SWMR mode, where a truncated file hangs reads
        try:
            f = h5py.File(path, "r", swmr=True)
        except OSError as exc2:  # corrupt, or a writer entering SWMR mode this instant
            raise OSError(f"{path}: cannot open ({_reason(exc2)})") from None
    missing = [what for what, there in (("/traces/time", "traces/time" in f), ("/status", "status" in f),
                                        ("attribute 'started'", "started" in f.attrs)) if not there]
    if missing:
        f.close()
        raise RunFileError(f"{path}: not a workbench run file (no {', '.join(missing)})")
    return f


def _text(value):
    return value.decode(errors="replace") if isinstance(value, bytes) else value


def run_info(f: h5py.File) -> dict:
    """What a run file says about its run: the root attributes, /status and /run_end
    (finished, error, wall_time_s, ...) merged. 'running' also means killed."""
    info = {k: _text(v) for k, v in f.attrs.items()}
    for name in ("status", "run_end"):
        if f.swmr_mode and f.mode == "r" and name in f:  # a SWMR reader sees new values
            f[name].refresh()
    if "status" in f:
        info["status"] = _text(f["status"][0])
    if "run_end" in f and f["run_end"][0]:
        try:
            info |= json.loads(f["run_end"][0])
        except ValueError:  # cut by a kill while it was written
            info["run_end"] = _text(f["run_end"][0])
    return info


def run_status(path: Path | str) -> str:
    """'complete', 'failed', 'interrupted', 'running' (or killed), 'missing' or 'unreadable'."""
    path = Path(path)
    if not path.exists():
        return "missing"
    try:
        with open_run(path) as f:
            return str(run_info(f).get("status", "unreadable"))
    except Exception:
        return "unreadable"


# ------------------------------------------------------------------------------ writing
def _reason(exc: Exception) -> str:
    text = str(exc)
    for marker in ("error message = '", "errno = "):
        if marker in text:
            return text.split(marker, 1)[1].split("'", 1)[0].split(",", 1)[0]
    return text.splitlines()[0] if text else type(exc).__name__


def _output_error(exc: Exception, path) -> OutputError:
    return OutputError(f"output: cannot write {path} ({_reason(exc)})", clean=False)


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


def _no_room(path: Path, left: float, need: float) -> str:
    """Why the next block does not fit, in words: the file-size limit (ulimit -f) when that
    is what binds, else a full disk."""
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY and left < shutil.disk_usage(path.parent).free:
        return (f"output: the file-size limit (ulimit -f: {limit / 1e3:.0f} kB) is reached for {path} "
                f"({left / 1e3:.0f} kB left under it, {need / 1e3:.0f} kB needed for the next block); "
                f"the disk is not full")
    return (f"output: no space left for {path} ({left / 1e3:.0f} kB free, {need / 1e3:.0f} kB needed "
            f"for the next block)")


# Streams are compressed (scenario output.compress) with HDF5's shuffle + deflate (level 1),
# off by default: about 160 ns per sample on top of the master's own cost. Both filters are in
# every HDF5 library, so any reader (h5py, netCDF, MATLAB, h5netcdf) opens the file.
DEFLATE_LEVEL = 1


def _growing(group: h5py.Group, name: str, row_shape: tuple = (), unit: str = "",
             rows: int | None = None, dtype: str = "f8", compress: bool = False) -> h5py.Dataset:
    """An empty dataset (float64 unless told) that grows along axis 0, with CF's
    `units` attribute (and `unit`, which the workbench's own readers take)."""
    per_chunk = rows or max(1, 8192 // (8 * math.prod(row_shape)))
    filters = {"compression": "gzip", "compression_opts": DEFLATE_LEVEL, "shuffle": True} if compress else {}
    ds = group.create_dataset(name, shape=(0, *row_shape), maxshape=(None, *row_shape),
                              dtype=dtype, chunks=(per_chunk, *row_shape), **filters)
    ds.attrs["units"] = unit
    ds.attrs["unit"] = unit
    return ds


def _filtered(data: np.ndarray) -> bytes:
    """One chunk as HDF5's shuffle + deflate filters would store it (for direct writes)."""
    shuffled = data.view(np.uint8).reshape(-1, data.itemsize).T
    return zlib.compress(shuffled.tobytes(), DEFLATE_LEVEL)


def _exact(ds: h5py.Dataset, data: np.ndarray) -> np.ndarray:
    """Float values as the integer dtype of `ds`, when each is a whole number within the
    dtype's range that a float64 holds exactly (up to 2**53); else an OutputError naming
    the dataset and the value (never a value cast to something else)."""
    dtype = ds.id.dtype
    info = np.iinfo(dtype)
    lo, hi = max(float(info.min), -2.0**53), min(float(info.max), 2.0**53)
    with np.errstate(invalid="ignore"):  # NaN compares False: found below
        good = (data >= lo) & (data <= hi) & (np.trunc(data) == data)
    if not good.all():
        bad = data[~good].flat[0]
        raise OutputError(f"{ds.name}: {float(bad)!r} cannot be recorded exactly as {dtype} "
                          f"(whole numbers within {int(lo)}..{int(hi)})", clean=True)
    with np.errstate(all="raise"):
        return np.ascontiguousarray(data, dtype=dtype)


class _Extent:
    """What appending to one dataset needs to know, asked of HDF5 once when a Stream
    creates it (asking per block costs more than the write): its row count, kept here
    as blocks are written (only this process writes it), its dtype and whether its
    chunks go through filters."""

    __slots__ = ("rows", "dtype", "filtered")

    def __init__(self, ds: h5py.Dataset):
        dsid = ds.id
        self.rows, self.dtype = dsid.shape[0], dsid.dtype
        self.filtered = dsid.get_create_plist().get_nfilters() > 0


def _put(ds: h5py.Dataset, data: np.ndarray, chunk_rows: int = 0, extent: _Extent | None = None) -> None:
    """Append `data` (rows along axis 0) to `ds` through h5py's low-level API: its
    slicing machinery costs several times the write itself for blocks this small. A
    block that is exactly one new chunk (`chunk_rows`) is written as that chunk, past
    the selection and the chunk cache (half the time again). `extent`: the dataset's
    facts held by the caller, updated here (None: asked of HDF5)."""
    dsid = ds.id
    ext = extent or _Extent(ds)
    n, dtype = ext.rows, ext.dtype
    data = _exact(ds, data) if dtype.kind in "iu" and data.dtype.kind == "f" else \
        np.ascontiguousarray(data, dtype=dtype)
    dsid.set_extent((n + len(data), *data.shape[1:]))
    ext.rows = n + len(data)  # the extent is set: a failed write below breaks the file anyway
    if chunk_rows and data.ndim == 1 and len(data) == chunk_rows and n % chunk_rows == 0:
        dsid.write_direct_chunk((n,), _filtered(data) if ext.filtered else data)
        return
    file_space = dsid.get_space()
    file_space.select_hyperslab((n,) + (0,) * (data.ndim - 1), data.shape)
    dsid.write(_memory_space(data.shape), file_space, data)


@functools.lru_cache(maxsize=64)
def _memory_space(shape: tuple) -> h5s.SpaceID:
    """The memory dataspace of a block's shape: a table grows by one row at a time, and
    a dataspace made per row costs as much as the row's write."""
    return h5s.create_simple(shape)


def _append(recorder: "Recorder | None", datasets: list, columns: list, chunk_rows: int = 0,
            extents: list | None = None) -> None:
    """Append columns[j] (rows along axis 0) to datasets[j], flushing each: a SWMR
    reader, or the file left by a SIGKILL, then has every row. `chunk_rows`: the
    datasets' chunk length, when blocks of that length may fill whole chunks;
    `extents`: the datasets' `_Extent`s, when the caller holds them."""
    if recorder is not None:
        recorder.ensure_room(sum(c.nbytes for c in columns))
    ds = None
    try:
        for j, (ds, col) in enumerate(zip(datasets, columns)):
            if len(col):
                _put(ds, col, chunk_rows, extents[j] if extents else None)
                ds.id.flush()
    except OutputError:  # a value refused before it was written (_exact): the file is intact
        raise
    except (OSError, RuntimeError) as exc:  # h5py reports a failed write as either
        if recorder is not None:
            recorder.broken = True
        raise _output_error(exc, ds.file.filename if ds else "run file") from None


class Stream:
    """A set of channels sharing one time base, buffered (as float64) and appended in
    blocks. A channel is (name, unit) or (name, unit, dtype): Integer and Boolean FMU
    outputs keep their dtype in the file. The block cells of a channel named in `bits`
    (dtype int64 or uint64) hold the 8 bytes of its integer, not a float: a 64-bit
    value is written exactly at any value of its type."""

    def __init__(self, group: h5py.Group, channels: Sequence[tuple[str, str]], block_rows: int,
                 recorder: "Recorder | None" = None, bits: Sequence[str] = ()):
        self.recorder = recorder
        self.names = [c[0] for c in channels]
        self.bits = {self.names.index(name): np.dtype(c[2]) for name in bits
                     for c in channels if c[0] == name}
        if any(dt.kind not in "iu" or dt.itemsize != 8 for dt in self.bits.values()):
            raise ValueError("a stream's bit columns must be int64 or uint64")
        self.block = np.empty((block_rows, len(channels)))
        self.rows = 0
        # A chunk per block when the block is neither tiny nor huge: each full block is
        # then written as one chunk (see _put).
        self.chunk_rows = rows = (block_rows if 64 <= block_rows <= 1 << 14
                                  else max(256, min(block_rows, 1 << 14)))
        self.datasets = [_growing(group, c[0], unit=c[1], rows=rows, dtype=c[2] if len(c) > 2 else "f8",
                                  compress=recorder is not None and recorder.compress)
                         for c in channels]
        if self.names and self.names[0] == "time":  # the group's coordinate (netCDF/xarray)
            time = self.datasets[0]
            time.make_scale("time")
            for ds in self.datasets[1:]:
                ds.dims[0].attach_scale(time)
        self.extents = [_Extent(ds) for ds in self.datasets]

    def row(self) -> np.ndarray:
        """The next row to fill in place; call `commit` once it is filled."""
        return self.block[self.rows]

    def commit(self) -> bool:
        """Count the filled row; True when the block is full and should be written."""
        self.rows += 1
        return self.rows == len(self.block)

    def write(self) -> None:
        if self.rows:
            data = self.block[: self.rows]
            bits = self.bits
            _append(self.recorder, self.datasets,
                    [data[:, j].view(bits[j]) if j in bits else data[:, j] for j in range(data.shape[1])],
                    self.chunk_rows, self.extents)
            self.rows = 0


class Table:
    """Columns of one table; `append(row)` and `extend(rows)` write at once. A column is
    (name, unit) for float64 or (name, unit, dtype), e.g. "i8" for counts. The first
    column is the table's coordinate: an HDF5 dimension scale the others are attached
    to, so netCDF readers (xarray) index the table by it."""

    def __init__(self, recorder: "Recorder", group: h5py.Group, columns: Sequence[tuple]):
        self.recorder, self.names = recorder, [c[0] for c in columns]
        self.datasets = [_growing(group, c[0], unit=c[1], rows=256, dtype=c[2] if len(c) > 2 else "f8")
                         for c in columns]
        self.integer = [j for j, ds in enumerate(self.datasets) if ds.dtype.kind in "iu"]
        self.extents = [_Extent(ds) for ds in self.datasets]
        if self.datasets:
            self.datasets[0].make_scale(self.names[0])
            for ds in self.datasets[1:]:
                ds.dims[0].attach_scale(self.datasets[0])

    def append(self, row: Sequence[float]) -> None:
        self.extend([row])

    def extend(self, rows) -> None:
        """Append a 2-D block, one row per table row, one column per table column."""
        data = np.asarray(rows, dtype="f8").reshape(-1, len(self.names))
        for j in self.integer:  # a count that is not a whole number is a bug, not a value
            col = data[:, j]
            if not (np.isfinite(col).all() and (col == np.round(col)).all()):
                raise ValueError(f"table column '{self.names[j]}' holds counts; got {col.tolist()}")
        if len(data):
            _append(self.recorder.writable(), self.datasets, list(data.T), extents=self.extents)

    def __len__(self) -> int:
        return self.datasets[0].shape[0] if self.datasets else 0


class Scalars:
    """Named float values, NaN until `set(name, value)` writes one (flushed at once)."""

    def __init__(self, recorder: "Recorder", group: h5py.Group, names: Sequence[tuple[str, str]]):
        self.recorder, self.datasets = recorder, {}
        for name, unit in names:
            ds = self.datasets[name] = group.create_dataset(name, data=np.full(1, np.nan))
            ds.attrs["unit"] = unit

    def set(self, name: str, value: float) -> None:
        self.recorder.writable()
        if name not in self.datasets:
            raise KeyError(f"no scalar '{name}' (declared: {', '.join(self.datasets)})")
        try:
            self.datasets[name][0] = float(value)
            self.datasets[name].flush()
        except (OSError, RuntimeError) as exc:
            self.recorder.broken = True
            raise _output_error(exc, self.recorder.path) from None


class Array:
    """A growing float64 array of rows of one shape; `append` adds one row or a stack."""

    def __init__(self, recorder: "Recorder", ds: h5py.Dataset):
        self.recorder, self.datasets, self.row_shape = recorder, [ds], ds.shape[1:]
        self.extents = [_Extent(ds)]

    def append(self, rows: np.ndarray) -> None:
        data = np.asarray(rows, dtype="f8")
        data = data[None] if data.shape == self.row_shape else data.reshape(-1, *self.row_shape)
        if len(data):
            _append(self.recorder.writable(), self.datasets, [data], extents=self.extents)


def _create(path: Path) -> h5py.File:
    """A new HDF5 file at `path`. A reader's lock must not stop it: an old file that a
    reader holds is unlinked (the reader keeps its copy), and a reader opening the new
    file at the instant it is created is waited for."""
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass
    for attempt in range(40):
        try:
            return h5py.File(path, "w", libver="latest")
        except BlockingIOError:
            if attempt == 39:
                raise
            time.sleep(0.05)


class Recorder:
    """One run file. Create it, add streams and results, `start()` (enters SWMR), write,
    `close`. It is also the `icpwb.cosim.plugins.ResultSink` that controllers write into."""

    def __init__(self, path: Path, attrs: dict, compress: bool = False):
        # A rerun never destroys a finished run: the file is made under a temporary name
        # and takes `path` only when the run starts stepping (`start`); a run that fails
        # before that leaves an existing file at `path` alone and ends as run.failed.h5.
        self.final = Path(path)
        self.path = setup_name(self.final)
        self.compress = compress  # the streams' shuffle + deflate filters
        self.final.parent.mkdir(parents=True, exist_ok=True)
        self.partial_error: str | None = None
        self.broken = False  # HDF5 failed a write: the file must not be written again
        self.started = False
        self.file = _create(self.path)
        for key, value in attrs.items():
            self.file.attrs[key] = value if not isinstance(value, (dict, list)) else json.dumps(value)
        self.file.attrs["started"] = now()
        self.status = self.file.create_dataset("status", data=np.array([b"running"], dtype="S16"))
        self.run_end = self.file.create_dataset("run_end", data=np.array([b""], dtype=f"S{RUN_END_BYTES}"))
        for ds in (self.status, self.run_end):  # each its own (length-1) netCDF dimension
            ds.make_scale(ds.name.strip("/"))
        for group in ("traces", "controller", "beats", "learning"):
            self.file.require_group(group)
        self.streams: dict[str, Stream] = {}
        self.results: list = []  # the tables, scalars and arrays declared

    def stream(self, group: str, channels: Sequence[tuple[str, str]], block_rows: int,
               bits: Sequence[str] = ()) -> Stream:
        """A new stream in `group`; `bits`: 64-bit integer channels whose block cells hold
        their 8 bytes (Stream)."""
        s = Stream(self.file[group], channels, block_rows, self, bits)
        self.streams[group] = s
        return s

    # ResultSink: declared before start(), written while the run goes on
    def _group(self, path: str) -> h5py.Group:
        if self.file is None or self.started:
            raise RuntimeError(f"run file result '{path}' declared after the run "
                               f"{'ended' if self.file is None else 'started'}: declare results "
                               "before Recorder.start (in open_results)")
        path = path.strip("/")
        return self.file.require_group(path) if path else self.file

    def table(self, path: str, columns: list[tuple], attrs: dict | None = None) -> Table:
        """A table of columns (name, unit[, dtype]; float64 unless told): one resizable
        dataset per column under the group `path`; `attrs` go on the group (they cannot
        change once started)."""
        group = self._group(path)
        for key, value in (attrs or {}).items():
            group.attrs[key] = value if not isinstance(value, (dict, list)) else json.dumps(value)
        return self._result(Table(self, group, columns))

    def scalars(self, path: str, names: list[tuple[str, str]]) -> Scalars:
        """Named float values (name, unit) under the group `path`, NaN until set."""
        return self._result(Scalars(self, self._group(path), names))

    def array(self, path: str, row_shape: tuple, unit: str) -> Array:
        """A dataset `path` of shape (0, *row_shape) that grows along axis 0."""
        parent, _, name = path.strip("/").rpartition("/")
        group = self._group(parent)
        return self._result(Array(self, _growing(group, name, tuple(row_shape), unit)))

    def _result(self, result):
        self.results.append(result)
        return result

    def writable(self) -> "Recorder":
        """This recorder, if its file can still be written (OutputError otherwise)."""
        if self.file is None or self.broken:
            raise OutputError(f"output: {self.path} is closed" if self.file is None else
                              f"output: {self.path} cannot be written any more ({self.partial_error})")
        return self

    def start(self) -> None:
        """Enter SWMR mode: from here on readers may open the file while it grows."""
        for attempt in range(40):
            try:
                self.file.swmr_mode = True
                break
            except RuntimeError as exc:  # HDF5 relocks the file: a reader may hold it a moment
                if "lock" not in str(exc) or attempt == 39:
                    raise
                time.sleep(0.05)
        self.file.flush()
        self._settle(self.final)
        self.started = True

    def _settle(self, target: Path) -> None:
        """Give the (open) file its name for readers: the rename keeps the handle valid."""
        if self.path != target:
            os.replace(self.path, target)
            self.path = target

    def ensure_room(self, nbytes: int) -> None:
        """Refuse a block that would leave less than the margin: HDF5 does not survive a
        failed write well, so a full disk is detected before it happens."""
        left = room_left(self.path)
        if left < 2 * nbytes + MARGIN_BYTES:
            raise OutputError(_no_room(self.path, left, 2 * nbytes + MARGIN_BYTES), clean=True)

    def flush(self) -> None:
        for s in self.streams.values():
            s.write()
        try:
            self.file.flush()
        except (OSError, RuntimeError) as exc:
            self.broken = True
            raise _output_error(exc, self.path) from None

    def sync(self) -> bool:
        """Write every buffered row. True if the file can still be read and written
        (results, the final status); otherwise `partial_error` says why."""
        if self.file is None or self.broken:
            return False
        try:
            self.flush()
        except OutputError as exc:  # a full disk keeps what is already on disk
            self.partial_error, self.broken = str(exc), self.broken or not exc.clean
        except Exception as exc:
            self.partial_error, self.broken = f"{type(exc).__name__}: {exc}", True
        return not self.broken

    def close(self, status: str, error: str | None = None, extra_attrs: dict | None = None) -> None:
        """Write what is buffered, then /run_end and /status, and close. The file is never
        reopened, so readers holding it do not matter."""
        if self.file is None:
            return
        if self.sync():
            try:
                self.run_end[0] = run_end_bytes(status, error, extra_attrs)
                self.run_end.flush()
                self.status[0] = status.encode()
                self.status.flush()
                self.file.flush()
            except Exception as exc:
                self.partial_error, self.broken = self.partial_error or f"{type(exc).__name__}: {exc}", True
        # Drop every handle before closing: after a failed write HDF5 cannot flush them,
        # and handles left to the garbage collector would be released into a broken file.
        for obj in [*self.streams.values(), *self.results]:
            obj.datasets = type(obj.datasets)()
        self.streams, self.status, self.run_end = {}, None, None
        try:
            self.file.close()
        except Exception:
            pass
        self.file = None
        gc.collect()
        if not self.started:  # ended during setup: never over a finished run
            try:
                self._settle(setup_target(self.final))
            except OSError:
                pass


def setup_name(final: Path) -> Path:
    """Where a run file is written until its run starts stepping."""
    return final.with_name(f".{final.name}.setup")


def setup_target(final: Path) -> Path:
    """Where a run file that ended during setup goes: `final`, unless a finished run is
    there (then `run.failed.h5` beside it)."""
    return final if not final.exists() else final.with_name(final.stem + ".failed" + final.suffix)


def settle_setup_file(final: Path) -> Path | None:
    """The file of a run that died during setup (if any), moved to `setup_target`."""
    left = setup_name(final)
    if not left.exists():
        return None
    target = setup_target(final)
    os.replace(left, target)
    return target


def run_end_bytes(status: str, error: str | None, extra: dict | None = None) -> bytes:
    """The /run_end JSON, at most RUN_END_BYTES long: a long error is cut to fit."""
    end = {"status": status, "finished": now(), "error": error, **(extra or {})}
    data, cut = _json(end), len(error or "")
    while len(data) > RUN_END_BYTES and cut > 0:
        cut = cut * 3 // 4
        end["error"] = error[:cut] + " [...]"
        data = _json(end)
    if len(data) > RUN_END_BYTES:  # the extras alone are too long
        data = _json({k: end[k] for k in ("status", "finished", "error")} | {"run_end_cut": True})
    return data[:RUN_END_BYTES]


def _json(value: dict) -> bytes:
    return json.dumps(value, ensure_ascii=False, default=_jsonable).encode()


def _jsonable(value):
    return value.tolist() if hasattr(value, "tolist") else str(value)


def write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False, default=float) + "\n")
    os.replace(tmp, path)
