"""`icpwb report`: figures (PNG and PDF) and tables (Markdown and CSV) of a run, of
several runs side by side, or of a batch folder.

File names say what a figure shows; one that reproduces a figure of the paper starts
with its number (`fig3_tracking_*`; the learning layer's `fig4_*` .. `fig6_*`). Trace
figures take a time window and draw per-beat envelopes where the window's beats would
merge at the figure's pixel width.
"""
from __future__ import annotations

import csv as _csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from icpwb.cosim import plugins
from .figures import (MIN_PX_PER_BEAT, axes_width_px, draw_series, needs_envelope, pyplot,
                      save_figure, window)
from .beats import COLUMNS as BEAT_COLUMNS
from .metrics import beat_table
from .recorder import open_run, run_info


def _json_attr(f, name: str) -> dict:
    value = f.attrs.get(name)
    try:
        return json.loads(value) if value is not None else {}
    except (TypeError, ValueError):
        return {}


def roles_of(f) -> dict[str, str]:
    """role -> channel, as the run recorded it."""
    return _json_attr(f, "roles")


def references_of(f) -> dict[str, str]:
    """role -> the controller's log channel of its reference, as the run recorded it."""
    return _json_attr(f, "references")


ROLE_ORDER = ("icp", "position", "velocity", "current", "ecg", "balloon_volume")
ROLE_LABELS = {"icp": "ICP", "position": "motor position", "velocity": "motor velocity",
               "current": "motor current", "ecg": "ECG", "balloon_volume": "balloon volume"}
ENVELOPE_NOTE = "per-beat envelope: band = min..max of each beat, line = its mean"
BIN_NOTE = "no beats: band = min..max of each two-pixel bin, line = its mean"
OUTLINE_NOTE = "per-beat envelope: thin lines = min and max of each beat, thick line = its mean"


def ordered_channels(f) -> list[tuple[str, str | None]]:
    """(channel, role) of the recorded traces: ICP first, then the other roles in
    ROLE_ORDER, then the channels without a role in recorded order."""
    traces = [n for n in f["traces"] if n != "time"]
    by_channel = {ch: role for role, ch in roles_of(f).items()}
    rank = {role: i for i, role in enumerate(ROLE_ORDER)}
    key = lambda ch: rank.get(by_channel.get(ch), len(ROLE_ORDER) + (ch not in by_channel))  # noqa: E731
    return [(ch, by_channel.get(ch)) for ch in sorted(traces, key=key)]


def unit_of(ds) -> str:
    return _text(ds.attrs.get("units", ds.attrs.get("unit", "")))


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def beat_starts(f) -> np.ndarray | None:
    """Beat start times [s]: the run's /beats table, else detected from its ECG role
    (a live or killed file has no /beats yet); None without either."""
    if "beats" in f and "start_s" in f["beats"] and len(f["beats"]["start_s"]):
        return f["beats"]["start_s"][:]
    table = beat_table(f, roles_of(f))
    return table["start_s"] if table is not None and table["start_s"].size else None


def per_beat_rows(f) -> dict[str, np.ndarray] | None:
    """The /beats table (icpwb.cosim.results.beats.COLUMNS), else computed from the ECG
    and ICP roles (a live or killed file, or one written before a column existed)."""
    names = [name for name, _ in BEAT_COLUMNS]
    if "beats" in f and all(k in f["beats"] for k in names):
        b = f["beats"]
        n = min(len(b[k]) for k in names)
        if n:
            return {k: b[k][:n] for k in names}
    table = beat_table(f, roles_of(f))
    return table if table is not None and table["p2p"].size else None


def run_span(f) -> tuple[float, float]:
    """First and last recorded trace time [s]."""
    time = f["traces"]["time"]
    return (float(time[0]), float(time[-1])) if len(time) else (0.0, 0.0)


def resolve_window(spans: list[tuple[float, float]], t0: float | None, t1: float | None
                   ) -> tuple[float, float]:
    """[t0, t1] against the runs' spans: a missing bound is the earliest start or the
    latest end; a window that is empty or misses every run is a ValueError."""
    lo, hi = min(s for s, _ in spans), max(e for _, e in spans)
    a = lo if t0 is None else float(t0)
    b = hi if t1 is None else float(t1)
    if not b > a:
        raise ValueError(f"time window --t0 {a:g} --t1 {b:g}: t1 must be greater than t0")
    if b < lo or a > hi:
        raise ValueError(f"time window --t0 {a:g} --t1 {b:g} lies outside the recorded "
                         f"{lo:g} .. {hi:g} s")
    return a, b


def window_suffix(t0: float | None, t1: float | None) -> str:
    """'' for the whole run, else '_t<t0>-<t1>s' (the window, in the file name)."""
    if t0 is None and t1 is None:
        return ""
    fmt = lambda v: "" if v is None else f"{float(v):g}"  # noqa: E731
    return f"_t{fmt(t0)}-{fmt(t1)}s"


def draw_traces(f, t0: float | None = None, t1: float | None = None) -> Any:
    """The recorded plant traces over [t0, t1], one panel each, ICP on top (see
    `ordered_channels`); a long window gets per-beat envelopes (figures.draw_series)."""
    plt = pyplot()
    t0, t1 = resolve_window([run_span(f)], t0, t1)
    tr = f["traces"]
    channels = ordered_channels(f)
    fig, axes = plt.subplots(len(channels), 1, sharex=True, squeeze=False,
                             figsize=(10, 1.6 * len(channels) + 0.6))
    fig.subplots_adjust(top=1 - 0.7 / fig.get_figheight())  # room for a two-line title, no more
    beats = beat_starts(f)
    enveloped = False
    for ax, (name, role) in zip(axes[:, 0], channels):
        series = window(tr, name, t0, t1)
        enveloped |= draw_series(ax, *series, beats)
        what = ROLE_LABELS.get(role, role) if role else None
        ax.set_ylabel(f"{what}\n{name} [{unit_of(tr[name])}]" if what else
                      f"{name}\n[{unit_of(tr[name])}]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 0].set_xlim(t0, t1)
    title = f"{_text(f.attrs.get('scenario_name', ''))}: {run_info(f).get('status', '')}, {t0:g} .. {t1:g} s"
    note = ENVELOPE_NOTE if beats is not None else BIN_NOTE
    fig.suptitle(title + (f"\n({note})" if enveloped else ""), fontsize=10)
    return fig


def traces_figure(f, out: Path, t0: float | None = None, t1: float | None = None) -> list[Path]:
    """`traces[_t<t0>-<t1>s].png/.pdf`: see `draw_traces`."""
    return save_figure(draw_traces(f, t0, t1), out, "traces" + window_suffix(t0, t1))


def draw_beats(f, t0: float | None = None, t1: float | None = None) -> Any | None:
    """Per-beat mean ICP (top) and peak-to-peak amplitude (bottom) against the beat's
    start time, over [t0, t1]; None for a run without beats."""
    rows = per_beat_rows(f)
    if rows is None:
        return None
    t0, t1 = resolve_window([run_span(f)], t0, t1)
    sel = (rows["start_s"] >= t0) & (rows["start_s"] <= t1)
    plt = pyplot()
    fig, (ax_m, ax_a) = plt.subplots(2, 1, sharex=True, figsize=(10, 4.6))
    start = rows["start_s"][sel]
    ax_m.plot(start, rows["mean"][sel], ".-", ms=3, lw=0.8)
    ax_a.plot(start, rows["p2p"][sel], ".-", ms=3, lw=0.8, color="C3")
    ax_m.set_ylabel("per-beat mean ICP\n[mmHg]", fontsize=8)
    ax_a.set_ylabel("per-beat peak-to-peak ICP\n[mmHg]", fontsize=8)
    ax_a.set_xlabel("beat start [s]")
    for ax in (ax_m, ax_a):
        ax.grid(alpha=0.3)
    ax_a.set_xlim(t0, t1)
    fig.suptitle(f"{_text(f.attrs.get('scenario_name', ''))}: {int(sel.sum())} beats, "
                 f"{t0:g} .. {t1:g} s", fontsize=10)
    return fig


def beats_figure(f, out: Path, t0: float | None = None, t1: float | None = None) -> list[Path]:
    """`icp_per_beat[_t<t0>-<t1>s].png/.pdf`: see `draw_beats`; [] without beats."""
    fig = draw_beats(f, t0, t1)
    return [] if fig is None else save_figure(fig, out, "icp_per_beat" + window_suffix(t0, t1))


def beats_tables(f, out: Path) -> list[Path]:
    """`beats.csv` and `beats.md`: the per-beat table (mean, peak-to-peak, AMP, P2/P1)."""
    table = beat_table(f, roles_of(f))
    if table is None or not table["p2p"].size:
        return []
    csv = out / "beats.csv"
    md = out / "beats.md"
    rows = list(zip(table["start_s"], table["mean"], table["p2p"], table["amp"], table["p2_p1"]))
    csv.write_text("beat,start_s,icp_mean_mmHg,icp_p2p_mmHg,icp_amp_mmHg,icp_p2_p1\n" +
                   "".join(f"{i},{s:.4f},{m:.4f},{a:.4f},{h:.4f},{r:.4f}\n"
                           for i, (s, m, a, h, r) in enumerate(rows)))
    lines = ["| beat | start [s] | mean ICP [mmHg] | peak-to-peak [mmHg] | AMP [mmHg] | P2/P1 |",
             "|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {i} | {s:.3f} | {m:.3f} | {a:.3f} | {h:.3f} | {r:.3f} |"
              for i, (s, m, a, h, r) in enumerate(rows)]
    lines += ["", f"mean over {len(rows)} beats: {np.mean(table['mean']):.3f} mmHg, "
                  f"peak-to-peak {np.mean(table['p2p']):.3f} mmHg, AMP {np.nanmean(table['amp']):.3f} mmHg"]
    md.write_text("\n".join(lines) + "\n")
    return [csv, md]


def summary_table(run: Path, out: Path) -> list[Path]:
    summary_path = run.parent / "summary.json"
    if not summary_path.exists():
        return []
    s = json.loads(summary_path.read_text())
    rows = [("scenario", s.get("scenario")), ("status", s.get("status")),
            ("sim time [s]", s.get("sim_time_s")), ("wall time [s]", s.get("wall_time_s")),
            ("real-time factor", s.get("real_time_factor"))]
    for k, v in (s.get("constraint_violations") or {}).items():
        rows.append((f"violations: {k}", v))
    timing = s.get("controller_timing_us") or {}
    for k in ("p50", "p99", "max"):  # durations; `n` counts the ticks timed
        if k in timing:
            rows.append((f"controller tick time {k} [µs]", timing[k]))
    if "n" in timing:
        rows.append(("controller ticks timed", timing["n"]))
    if "over_period" in timing:
        rows.append(("controller tick p99 over its period", timing["over_period"]))
    for block in ("tracking", "icp", "learning"):
        for k, v in (s.get(block) or {}).items():
            if not isinstance(v, (dict, list)):
                rows.append((f"{block}.{k}", v))
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    md = out / "summary.md"
    md.write_text("| quantity | value |\n|---|---|\n" +
                  "".join(f"| {k} | {fmt(v)} |\n" for k, v in rows))
    return [md]


def _controller(f, name: str | None) -> np.ndarray | None:
    ctl = f["controller"]
    return ctl[name][:] if name is not None and name in ctl else None


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-." else "_" for c in text).strip("_")


def runs_stem(prefix: str, labels: list[str], most: int = 80) -> str:
    """`<prefix>_<label>` for one run, `<prefix>_<a>_vs_<b>...` for several, and
    `<prefix>_<n>_runs` when that would be longer than `most` characters."""
    word = prefix.rsplit("_", 1)[-1] + "_"  # fig3_tracking + tracking_pid: fig3_tracking_pid
    slugs = [_slug(label) for label in labels]
    stem = f"{prefix}_" + "_vs_".join(x[len(word):] if x.startswith(word) else x for x in slugs)
    return stem if len(stem) <= most else f"{prefix}_{len(labels)}_runs"


def tracking_figure(runs: list[tuple[str, object]], out: Path, t0: float | None = None,
                    t1: float | None = None) -> list[Path]:
    """The paper's Fig. 3 as `fig3_tracking_<runs>.png/.pdf`: position (top) and current
    (bottom) of each controller against the reference, one column per run (channels found
    through the run's roles), over [t0, t1] (default: the last three seconds)."""
    plt = pyplot()
    cols = [(label, f) for label, f in runs
            if _controller(f, references_of(f).get("position")) is not None]
    if not cols:
        return []
    fig, axes = plt.subplots(2, len(cols), sharex=True, sharey="row", figsize=(4.2 * len(cols), 5),
                             squeeze=False)
    whole = t0 is None and t1 is None
    if whole:  # the last three beats, as in Fig. 3
        t_end = min(float(_controller(f, "time")[-1]) for _, f in cols)
        t0, t1 = max(0.0, t_end - 3.0), t_end
    t0, t1 = resolve_window([run_span(f) for _, f in cols], t0, t1)
    for j, (label, f) in enumerate(cols):
        roles = roles_of(f)
        ctl, tr = f["controller"], f["traces"]
        ax = axes[0, j]
        ax.plot(*window(ctl, references_of(f)["position"], t0, t1), color="0.5", lw=1.2,
                label="reference")
        pos = window(tr, roles.get("position"), t0, t1)
        if pos is not None:
            ax.plot(*pos, lw=0.9, label="position")
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
        cur = window(ctl, f"command.{roles['current']}", t0, t1) if "current" in roles else None
        if cur is not None:
            axes[1, j].plot(*cur, lw=0.8, color="C3")
        axes[1, j].grid(alpha=0.3)
        axes[1, j].set_xlabel("time [s]")
    axes[0, 0].set_ylabel("motor position [mm]")
    axes[1, 0].set_ylabel("motor current [A]")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[0, 0].set_xlim(t0, t1)
    stem = runs_stem("fig3_tracking", [label for label, _ in cols])
    return save_figure(fig, out, stem + ("" if whole else window_suffix(t0, t1)))



def draw_icp_overlay(runs: list[tuple[str, object]], t0: float | None = None,
                     t1: float | None = None) -> Any | None:
    """The ICP of several runs in one panel (top), then their per-beat mean ICP and
    peak-to-peak amplitude, over [t0, t1] (default: all of every run). Where one run's
    beats would merge at the pixel width, every run is drawn as its per-beat envelope.
    None when no run has an ICP role."""
    icp = [(label, f, roles_of(f).get("icp")) for label, f in runs]
    icp = [(label, f, ch) for label, f, ch in icp if ch in f["traces"]]
    if not icp:
        return None
    t0, t1 = resolve_window([run_span(f) for _, f, _ in icp], t0, t1)
    plt = pyplot()
    fig, (ax, ax_m, ax_a) = plt.subplots(3, 1, sharex=True, figsize=(10, 7.2),
                                         gridspec_kw={"height_ratios": [3, 2, 2]})
    fig.subplots_adjust(top=1 - 0.7 / fig.get_figheight())
    series = [(label, f, window(f["traces"], ch, t0, t1)) for label, f, ch in icp]
    width = axes_width_px(ax)
    force = False
    for _, f, (time, _) in series:
        beats = beat_starts(f)
        if beats is not None and time.size:
            n = int(np.count_nonzero((beats >= time[0]) & (beats <= time[-1])))
            force |= needs_envelope(n, width, MIN_PX_PER_BEAT)
    for k, (label, f, (time, x)) in enumerate(series):
        color = f"C{k % 10}"
        draw_series(ax, time, x, beat_starts(f), color=color, label=label, force_envelope=force,
                    outline=True)
        rows = per_beat_rows(f)
        if rows is not None:
            sel = (rows["start_s"] >= t0) & (rows["start_s"] <= t1)
            ax_m.plot(rows["start_s"][sel], rows["mean"][sel], ".-", ms=3, lw=0.8, color=color)
            ax_a.plot(rows["start_s"][sel], rows["p2p"][sel], ".-", ms=3, lw=0.8, color=color)
    ax.set_ylabel("ICP [mmHg]")
    ax_m.set_ylabel("per-beat mean ICP\n[mmHg]", fontsize=8)
    ax_a.set_ylabel("per-beat peak-to-peak\nICP [mmHg]", fontsize=8)
    ax_a.set_xlabel("time [s]")
    for a in (ax, ax_m, ax_a):
        a.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right", ncol=min(3, len(series)))
    ax_a.set_xlim(t0, t1)
    fig.suptitle(f"ICP of {len(series)} runs, {t0:g} .. {t1:g} s" +
                 (f"\n({OUTLINE_NOTE})" if force else ""), fontsize=10)
    return fig


def icp_overlay_figure(runs: list[tuple[str, object]], out: Path, t0: float | None = None,
                       t1: float | None = None) -> list[Path]:
    """`icp_overlay_<runs>[_t<t0>-<t1>s].png/.pdf`: see `draw_icp_overlay`."""
    fig = draw_icp_overlay(runs, t0, t1)
    if fig is None:
        return []
    stem = runs_stem("icp_overlay", [label for label, _ in runs]) + window_suffix(t0, t1)
    return save_figure(fig, out, stem)


def tracking_table(runs: list[tuple[str, Path]], out: Path) -> list[Path]:
    """Table II: NRMSE and MATE per run, from each run's summary.json."""
    rows = []
    for label, run in runs:
        s = json.loads((run.parent / "summary.json").read_text()) if (run.parent / "summary.json").exists() else {}
        tr = s.get("tracking") or {}
        if "nrmse_pct" in tr:
            rows.append((label, tr["nrmse_pct"], tr["mate_mm"],
                         (s.get("constraint_violations") or {})))
    if not rows:
        return []
    md, csv = out / "tracking.md", out / "tracking.csv"
    lines = ["| controller | NRMSE [%] | max. error [mm] | violations (pos/vel/cur) |", "|---|---:|---:|---|"]
    for label, nrmse, mate_mm, cv in rows:
        lines.append(f"| {label} | {nrmse:.1f} | {mate_mm:.3f} | {cv.get('position')}/"
                     f"{cv.get('velocity')}/{cv.get('current')} |")
    md.write_text("\n".join(lines) + "\n")
    csv.write_text("run,nrmse_pct,mate_mm\n" + "".join(f"{l},{n:.4f},{m:.5f}\n" for l, n, m, _ in rows))
    return [md, csv]


# -- sweeps ----------------------------------------------------------------------------

BATCH_COLUMNS = ("label", "status", "stop_reason", "icp_mean_mmHg", "icp_p2p_mmHg",
                 "amplification", "max_mean_increase_pct", "nrmse_pct", "violations",
                 "realtime_factor", "run_file")
BATCH_METRICS = {"icp_mean_mmHg": "mean ICP [mmHg]", "icp_p2p_mmHg": "peak-to-peak ICP [mmHg]",
                 "amplification": "amplification", "max_mean_increase_pct": "max. mean rise [%]",
                 "nrmse_pct": "tracking NRMSE [%]", "violations": "constraint violations",
                 "realtime_factor": "real-time factor"}


@dataclass
class Batch:
    """batch.csv: the swept columns (those before `label`) and one dict per run."""
    path: Path
    swept: list[str]
    rows: list[dict[str, str]]

    def numbers(self, column: str) -> np.ndarray:
        """The column as floats, NaN where empty or not a number."""
        return np.array([_number(r.get(column, "")) for r in self.rows])


def _number(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def read_batch(batch_dir: Path) -> Batch:
    """The batch index `batch_dir/batch.csv` (icpwb batch writes it): the swept parameters,
    then the columns of BATCH_COLUMNS."""
    path = Path(batch_dir) / "batch.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{batch_dir}: no batch.csv (a batch output folder has one)")
    with path.open(newline="") as stream:
        reader = _csv.DictReader(stream)
        header = list(reader.fieldnames or [])
        rows = list(reader)
    if "label" not in header:
        raise ValueError(f"{path}: no 'label' column (header: {', '.join(header)})")
    missing = [c for c in BATCH_COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
    return Batch(path, header[:header.index("label")], rows)


def _axis_values(batch: Batch, column: str) -> tuple[np.ndarray, list[str] | None]:
    """x positions of a swept column: its numbers, or (for text such as FMU paths)
    0, 1, ... in first-seen order with the texts as tick labels."""
    x = batch.numbers(column)
    if np.isfinite(x).all():
        return x, None
    texts = [r.get(column, "") for r in batch.rows]
    order = list(dict.fromkeys(texts))
    return np.array([order.index(t) for t in texts], float), order


def draw_batch(batch: Batch) -> Any:
    """The headline metrics (rows) against each swept parameter (columns): one point per
    run, lines joining runs that share every other swept value (colours: those values);
    failed runs are crosses on the bottom edge of each panel."""
    metrics = [m for m in BATCH_METRICS if np.isfinite(batch.numbers(m)).any()]
    if not metrics:
        metrics = ["realtime_factor"]
    swept = batch.swept or ["label"]
    plt = pyplot()
    fig, axes = plt.subplots(len(metrics), len(swept), squeeze=False, sharex="col",
                             figsize=(4.4 * len(swept) + 0.8, 2.0 * len(metrics) + 0.8))
    ok = np.array([r.get("status") == "complete" for r in batch.rows])
    for j, column in enumerate(swept):
        x, ticks = _axis_values(batch, column)
        others = [c for c in swept if c != column]
        groups = sorted(dict.fromkeys(tuple(r.get(c, "") for c in others) for r in batch.rows),
                        key=lambda key: [(math.isnan(_number(v)), _number(v), v) for v in key])
        for i, metric in enumerate(metrics):
            ax = axes[i, j]
            y = batch.numbers(metric)
            for g, key in enumerate(groups):
                sel = np.array([tuple(r.get(c, "") for c in others) == key for r in batch.rows])
                sel &= ok & np.isfinite(y)
                order = np.argsort(x[sel])
                label = ", ".join(f"{c.rsplit('.', 1)[-1]}={v}" for c, v in zip(others, key)) or None
                ax.plot(x[sel][order], y[sel][order], "o-", ms=4, lw=0.9, color=f"C{g % 10}",
                        label=label)
            if (~ok).any():
                ax.plot(x[~ok], np.zeros(int((~ok).sum())), "x", color="red", ms=7,
                        transform=ax.get_xaxis_transform(), clip_on=False,
                        label="failed")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(BATCH_METRICS.get(metric, metric), fontsize=8)
            if ticks is not None:
                ax.set_xticks(range(len(ticks)), ticks, rotation=20, fontsize=7)
            ax.tick_params(labelsize=7)
        axes[-1, j].set_xlabel(column, fontsize=8)
        if others and len(groups) > 1:
            axes[0, j].legend(fontsize=6, loc="best")
    fig.suptitle(f"{batch.path.parent.name}: {len(batch.rows)} runs, {int(ok.sum())} complete",
                 fontsize=10)
    fig.tight_layout()
    return fig


def batch_report(batch_dir: Path, out: Path | None = None) -> list[Path]:
    """`batch_metrics_vs_<swept>.png/.pdf` in `out` (default: <batch_dir>/report)."""
    batch = read_batch(batch_dir)
    out = Path(out) if out else Path(batch_dir) / "report"
    stem = "batch_metrics_vs_" + "_".join(_slug(c) for c in (batch.swept or ["label"]))
    return save_figure(draw_batch(batch), out, stem[:120])


def _plugin_figures(f, out: Path) -> list[Path]:
    """Figures that plug-ins add (entry-point group icpwb.reports); each returns [] for a
    run it has nothing to say about."""
    made: list[Path] = []
    for name, fig in plugins.reports():
        try:
            made += fig(f, out)
        except Exception as exc:  # a broken report plug-in must not take the others along
            print(f"icpwb: warning: report '{name}' failed: {type(exc).__name__}: {exc}"
                  .splitlines()[0], file=sys.stderr)
    return made


FIGURES = [traces_figure, beats_figure]  # per-run figures over a window
COMPARISONS = [icp_overlay_figure, tracking_figure]  # figures over several runs


def make_report(runs: list[Path] | Path, out: Path | None = None, t0: float | None = None,
                t1: float | None = None) -> list[Path]:
    """Figures and tables of one run, of several runs side by side (ICP overlay, Fig. 3,
    Table II), or of a batch folder (its batch.csv: metrics against the swept values).
    t0, t1 [s]: the time window of the trace figures (default: the whole run)."""
    runs = [Path(r) for r in (runs if isinstance(runs, (list, tuple)) else [runs])]
    if len(runs) == 1 and runs[0].is_dir():
        return batch_report(runs[0], out)
    for run in runs:
        if run.is_dir():
            raise ValueError(f"{run}: a batch folder is reported alone, not beside run files")
        if not run.is_file():
            raise FileNotFoundError(f"{run}: no such run file")
    made: list[Path] = []
    if len(runs) == 1:
        run = runs[0]
        out = Path(out) if out else run.parent / "report"
        out.mkdir(parents=True, exist_ok=True)
        with open_run(run) as f:
            _check(f, run)
            if t0 is not None or t1 is not None:  # fails before any figure; names get both
                t0, t1 = resolve_window([run_span(f)], t0, t1)
            for fig in FIGURES:
                made += fig(f, out, t0, t1)
            made += _plugin_figures(f, out)
            made += tracking_figure([(run.parent.name, f)], out, t0, t1)
            made += beats_tables(f, out)
        made += summary_table(run, out)
        made += tracking_table([(run.parent.name, run)], out)
        return made
    out = Path(out) if out else runs[0].parent.parent / "comparison"
    out.mkdir(parents=True, exist_ok=True)
    files = [open_run(r) for r in runs]
    try:
        labelled = []
        for run, f in zip(runs, files):
            _check(f, run)
            labelled.append((_run_label(run, [r for r in runs if r != run]), f))
        if t0 is not None or t1 is not None:
            t0, t1 = resolve_window([run_span(f) for _, f in labelled], t0, t1)
        for fig in COMPARISONS:
            made += fig(labelled, out, t0, t1)
    finally:
        for f in files:
            f.close()
    made += tracking_table([(_run_label(r, [o for o in runs if o != r]), r) for r in runs], out)
    return made


def _run_label(run: Path, others: list[Path]) -> str:
    """The run folder's name, with its parent's where another run's folder has the same name."""
    clash = any(o.parent.name == run.parent.name for o in others)
    return f"{run.parent.parent.name}/{run.parent.name}" if clash else run.parent.name


def _check(f, run: Path) -> None:
    if "traces" not in f or "time" not in f["traces"]:
        raise ValueError(f"{run}: not a workbench run file (no /traces/time)")
