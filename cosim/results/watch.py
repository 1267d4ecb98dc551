"""`icpwb watch RUN.h5`: a live view of a run file, refreshed once a second.

Two panels: ICP, and the motor position with its reference (the controller's log
channel the run recorded for the position role), over the last `window` seconds of
simulated time. The file is opened for SWMR reading (`recorder.open_run`), so a run
still being written, finished, failed or killed can be watched; each refresh reads the
datasets' new lengths, cut to the channels' common length. The title says the run's
status (its error when it failed), the simulated time reached and, under real-time
pacing, the lateness of the ticks so far (/pacing).

A live view needs a display; without one (or with `--out PNG`) the figure is written
to a PNG at each refresh, `--once` writes one snapshot and returns.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from icpwb.errors import ConfigError, OutputError
from .figures import DPI, draw_series, pyplot
from .recorder import RunFileError, open_run, run_info, setup_name
from .report import beat_starts, references_of, roles_of, unit_of

__all__ = ["Frame", "WatchError", "read_frame", "watch"]

REFRESH_S = 1.0
OPEN_TRIES_S = 5.0  # a file being created or entering SWMR mode refuses readers a moment
SETUP_WAIT_S = 600.0  # a live view started with the run waits for its set-up (FMU builds)
STALLED_S = 10.0  # a 'running' file without new rows this long: its writer may be dead


class WatchError(OutputError, ValueError):
    """A run file that cannot be watched: missing, not a run file, nothing to show."""


@dataclass
class Frame:
    """What one refresh shows: the window's series (time, values) and the run's state."""
    status: str
    error: str | None
    name: str
    t_end: float
    icp: tuple[np.ndarray, np.ndarray] | None
    icp_unit: str
    position: tuple[np.ndarray, np.ndarray] | None
    position_unit: str
    reference: tuple[np.ndarray, np.ndarray] | None
    beats: np.ndarray | None
    lateness_us: dict | None
    stalled_s: float = 0.0  # wall seconds without new rows while 'running'


def _refreshed(group: h5py.Group | None) -> int:
    """Refresh the group's datasets (a SWMR reader sees appended rows only then);
    the common length of its 1-D datasets (0 without any)."""
    if group is None:
        return 0
    lengths = []
    for ds in group.values():
        if isinstance(ds, h5py.Dataset) and ds.ndim == 1:
            if ds.file.swmr_mode:
                ds.refresh()
            lengths.append(len(ds))
    return min(lengths, default=0)


def _series(group: h5py.Group | None, name: str | None, n: int, t0: float
            ) -> tuple[np.ndarray, np.ndarray] | None:
    """(time, values) of group[name] from t0 on, within the group's first n rows."""
    if group is None or name is None or name not in group or n == 0:
        return None
    time_ = group["time"]
    i0 = int(np.searchsorted(time_[:n], t0, "left"))
    return time_[i0:n], group[name][i0:n]


def read_frame(f: h5py.File, window_s: float | None) -> Frame:
    """One refresh's data of an open run file; `window_s`: the last seconds shown
    (None: the whole run)."""
    info = run_info(f)
    traces, ctl = f["traces"], f.get("controller")
    n = _refreshed(traces)
    n_ctl = _refreshed(ctl)
    t_end = float(traces["time"][n - 1]) if n else 0.0
    t0 = -np.inf if window_s is None else t_end - window_s
    roles, refs = roles_of(f), references_of(f)
    icp_ch, pos_ch = roles.get("icp"), roles.get("position")
    late = None
    if "pacing" in f and "lateness_us" in f["pacing"]:
        m = _refreshed(f["pacing"])
        if m:
            from .metrics import percentiles_us

            late = percentiles_us(f["pacing"]["lateness_us"][:m])
            late["overruns"] = int(np.count_nonzero(f["pacing"]["overrun"][:m]))
    beats = beat_starts(f) if n else None
    return Frame(
        status=str(info.get("status", "unknown")), error=info.get("error"),
        name=str(info.get("scenario_name", Path(f.filename).parent.name)), t_end=t_end,
        icp=_series(traces, icp_ch, n, t0),
        icp_unit=unit_of(traces[icp_ch]) if icp_ch in traces else "",
        position=_series(traces, pos_ch, n, t0),
        position_unit=unit_of(traces[pos_ch]) if pos_ch in traces else "",
        reference=_series(ctl, refs.get("position"), n_ctl, t0),
        beats=beats, lateness_us=late)


def title_of(frame: Frame) -> str:
    """The figure's title: run, status (with the error), time reached, lateness."""
    head = f"{frame.name}: {frame.status} at t = {frame.t_end:.2f} s"
    if frame.status == "running" and frame.stalled_s >= STALLED_S:
        head += f" (no new rows for {frame.stalled_s:.0f} s: killed?)"
    if frame.error:
        head += f" ({frame.error})"
    late = frame.lateness_us
    if late and late.get("n"):
        head += (f"\ntick lateness p50 {late['p50']:.0f} us, p99 {late['p99']:.0f} us, "
                 f"max {late['max']:.0f} us, {late['overruns']} overruns")
    return head


def draw(fig: Any, frame: Frame) -> None:
    """Draw a frame into `fig` (two axes: ICP; position and reference)."""
    ax_icp, ax_pos = fig.axes
    for ax in (ax_icp, ax_pos):
        ax.cla()
        ax.grid(alpha=0.3)
    if frame.icp is not None:
        draw_series(ax_icp, *frame.icp, frame.beats, color="C3", label="ICP")
    ax_icp.set_ylabel(f"ICP [{frame.icp_unit}]" if frame.icp_unit else "ICP")
    if frame.position is not None:
        draw_series(ax_pos, *frame.position, frame.beats, color="C0", label="position")
    if frame.reference is not None:
        draw_series(ax_pos, *frame.reference, frame.beats, color="k", label="reference")
    ax_pos.set_ylabel(f"position [{frame.position_unit}]" if frame.position_unit else "position")
    ax_pos.set_xlabel("time [s]")
    for ax, what in ((ax_icp, frame.icp), (ax_pos, frame.position)):
        if what is None:
            ax.text(0.5, 0.5, "no data yet" if frame.t_end == 0 else "not recorded",
                    ha="center", va="center", transform=ax.transAxes)
        elif ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title_of(frame), fontsize=9)


def _open(path: Path, setup_wait_s: float, say: Callable[[str], None] | None = None) -> h5py.File:
    """The run file, opened for (SWMR) reading. A run still being set up (its file under
    the setup name) is waited for up to `setup_wait_s`; a file refusing readers for a
    moment (entering SWMR mode) up to OPEN_TRIES_S."""
    t0 = time.monotonic()
    tries_until = t0 + OPEN_TRIES_S
    told = False
    while True:
        if not path.exists():
            if not setup_name(path).exists():
                raise WatchError(f"{path}: no such run file")
            if time.monotonic() - t0 > setup_wait_s:
                raise WatchError(f"{path}: its run has not started stepping within "
                                 f"{setup_wait_s:g} s")
            if say is not None and not told:
                say(f"{path}: waiting for the run to start stepping")
                told = True
        else:
            try:
                return open_run(path)
            except RunFileError as exc:
                raise WatchError(str(exc).splitlines()[0]) from None
            except OSError as exc:
                if time.monotonic() > tries_until:
                    raise WatchError(f"{path}: cannot open: {exc}".splitlines()[0]) from None
        time.sleep(0.2)


def _save(fig: Any, out: Path) -> None:
    """Write the PNG under a temporary name, then rename: a viewer never sees half a file."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    fig.savefig(tmp, dpi=DPI, format="png")
    os.replace(tmp, out)


def _live_pyplot() -> Any:
    """pyplot on an interactive backend; WatchError without a display."""
    import matplotlib.pyplot as plt

    backend = plt.get_backend().lower()
    if backend in ("agg", "pdf", "ps", "svg", "cairo", "template", "pgf"):
        raise ConfigError("watch: no display for a live window (set DISPLAY, or give --out PNG "
                          "to write a snapshot at each refresh)")
    return plt


def watch(path: Path | str, out: Path | str | None = None, once: bool = False,
          window_s: float | None = 10.0, refresh_s: float = REFRESH_S,
          say: Callable[[str], None] | None = None) -> Frame:
    """Show the run file at `path`, refreshing every `refresh_s` until its run ends
    (complete, failed, interrupted) and, for a window, until it is closed. `out`: write
    the figure to this PNG at each refresh instead of a window; `once`: one refresh.
    Returns the last frame shown."""
    path = Path(path)
    if once and out is None:
        raise ConfigError("watch: --once needs --out PNG (a snapshot is written, not shown)")
    if window_s is not None and not window_s > 0:
        window_s = None  # the whole run
    out = Path(out) if out is not None else None
    plt = pyplot() if out is not None else _live_pyplot()
    f = _open(path, OPEN_TRIES_S if once else SETUP_WAIT_S, say)
    try:
        fig, _ = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        if out is None:
            plt.ion()
            plt.show(block=False)
        last_t, last_change = None, time.monotonic()
        while True:
            started = time.monotonic()
            frame = read_frame(f, window_s)
            if frame.t_end != last_t:
                last_t, last_change = frame.t_end, started
            frame.stalled_s = started - last_change
            draw(fig, frame)
            if out is not None:
                _save(fig, out)
            else:
                fig.canvas.draw_idle()
            if say is not None:
                say(title_of(frame).replace("\n", "; "))
            if once or frame.status != "running":
                break
            rest = refresh_s - (time.monotonic() - started)
            if out is None:
                if not plt.fignum_exists(fig.number):
                    break
                plt.pause(max(rest, 0.01))
            elif rest > 0:
                time.sleep(rest)
        if out is None and plt.fignum_exists(fig.number):
            plt.ioff()
            plt.show()  # the finished run stays on screen until the window is closed
        plt.close(fig)
        return frame
    finally:
        f.close()
