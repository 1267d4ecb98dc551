"""Figures and tables of the reference-learning (Bayesian optimisation) layer.

They read the `/learning` group of a run file (an open h5py File, from
`icpwb.cosim.results.recorder.open_run`) through `icpwb.learning.io`, and find the ICP, the position and its
reference through the file's `roles` and `references` attributes:

- `learning_curve_figure`: J of each iteration and the best J so far, against iteration;
- `bo_posterior_figure`: the paper's Fig. 4, the GP posterior mean, variance and
  acquisition over (delay, magnitude) at a few snapshots;
- `bo_iterations_figure`: Fig. 5, ICP and motor position during the first iterations;
- `final_modulation_figure`: Fig. 6, the baseline and the modulation with the best reference;
- `table3`: Table III, amplification, mean ICP increase and the optimal reference;
- `switch_dips`: the lowest piston position right after changes of the pulse and elsewhere;
- `contextual_figure`: learning over heart rates (icpwb.learning.schedule): J against the heart
  rate it was scored at, the recommended theta against heart rate, and each stage's
  amplification and mean rise beside those of theta* of the first stage;
- `safe_set_figure`: safe BO's safe set (where the acquisition is defined) growing;
- `learning_figures`: all of them, and nothing for a run without a learning layer.

Each function writes into the folder `out` and returns the paths it wrote: figures as
PNG and PDF (through `icpwb.cosim.results.figures`), tables as Markdown and CSV. `learning_figures`
is registered as a per-run report (entry-point group `icpwb.reports`).
"""
from __future__ import annotations

import csv as _csv
import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from icpwb.cosim.results.figures import pyplot, save_figure, window
from icpwb.cosim.results.report import references_of, roles_of

from .io import IterationRow, PeriodRow, has_learning, read_info, read_posterior, read_table

MAX_SNAPSHOTS = 6  # posterior columns of Fig. 4


# -- helpers -------------------------------------------------------------------------


def _signal_figure(f: h5py.File, t0: float, t1: float, figsize: tuple[float, float]
                   ) -> tuple[Any, Any, Any]:
    """A two-panel figure over [t0, t1]: ICP on top, motor position and reference below.
    Returns (figure, ICP axes, position axes)."""
    plt = pyplot()
    fig, (ax_icp, ax_pos) = plt.subplots(2, 1, sharex=True, figsize=figsize,
                                         gridspec_kw={"height_ratios": [3, 2]})
    traces, controller = f.get("traces"), f.get("controller")
    roles, references = roles_of(f), references_of(f)
    icp = window(traces, roles.get("icp"), t0, t1)
    if icp is not None:
        ax_icp.plot(*icp, lw=0.8, color="C0")
    ref = window(controller, references.get("position"), t0, t1)
    if ref is not None:
        ax_pos.plot(*ref, lw=1.2, color="0.55", label="reference")
    pos = window(traces, roles.get("position"), t0, t1)
    if pos is not None:
        ax_pos.plot(*pos, lw=0.8, color="C1", label="position")
    ax_icp.set_ylabel("ICP [mmHg]")
    ax_pos.set_ylabel("motor position [mm]")
    ax_pos.set_xlabel("time [s]")
    ax_pos.legend(fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=2, frameon=False)
    for ax in (ax_icp, ax_pos):
        ax.grid(alpha=0.3)
    ax_pos.set_xlim(t0, t1)
    return fig, ax_icp, ax_pos


def _snapshots(k: int, most: int = MAX_SNAPSHOTS) -> list[int]:
    """Up to `most` evenly spaced indices into k snapshots, always the first and last."""
    return sorted({int(round(i)) for i in np.linspace(0, k - 1, min(k, most))}) if k else []


def _fmt(value: float, spec: str) -> str:
    """`value` formatted with `spec`, or 'n/a' when it is NaN (an attribute not written)."""
    return "n/a" if math.isnan(value) else format(value, spec)


# -- figures and tables --------------------------------------------------------------


def draw_learning_curve(f: h5py.File) -> Any | None:
    """J of each scored iteration (dots; hollow: it hit the settling cap) and the best J
    so far (J is maximised), against iteration; the random initial points are shaded.
    None for a run without scored iterations."""
    it = read_table(f, IterationRow)
    if it is None or not np.isfinite(it.J).any():
        return None
    scored = np.isfinite(it.J)
    n, J = it.iteration[scored], it.J[scored]
    settled = it.settled[scored] > 0
    best = np.maximum.accumulate(J)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.8))
    n_random = read_info(f).n_random
    if not math.isnan(n_random) and n_random > 0:
        ax.axvspan(0.5, n_random + 0.5, color="0.5", alpha=0.12, lw=0,
                   label=f"random points ({int(n_random)})")
    ax.plot(n, J, "-", lw=0.6, color="C0", alpha=0.6)
    ax.plot(n[settled], J[settled], "o", ms=5, color="C0", label="J of the iteration")
    if (~settled).any():
        ax.plot(n[~settled], J[~settled], "o", ms=5, mfc="none", color="C0",
                label="J (hit the settling cap)")
    ax.step(n, best, where="post", lw=1.6, color="C3", label="best J so far")
    ax.set(xlabel="iteration", ylabel="J", title=f"learning curve: {int(scored.sum())} "
           f"iterations, best J {best[-1]:.4g} at iteration {int(n[int(np.argmax(J))])}")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return fig


def learning_curve_figure(f: h5py.File, out: Path) -> list[Path]:
    """`learning_curve.png/.pdf`: see `draw_learning_curve`; [] without iterations."""
    fig = draw_learning_curve(f)
    return [] if fig is None else save_figure(fig, out, "learning_curve")


def bo_posterior_figure(f: h5py.File, out: Path) -> list[Path]:
    """Fig. 4 (`fig4_bo_posterior`): the GP posterior mean, variance (std squared) and acquisition (mean +
    beta std, in units of J, maximised) over delay (x) and magnitude (y), one column per
    snapshot (up to six, evenly spaced, first and last included). Red dots are the points
    the GP was fitted on, the orange cross is the point proposed next."""
    snapshots = read_posterior(f)
    if snapshots is None:
        return []
    delay, magnitude, snap, post = snapshots
    after = snap.after_iteration.astype(int)
    next_point = np.column_stack([snap.next_delay_s, snap.next_magnitude_mm])
    evaluated = read_table(f, IterationRow)
    rows = [(post.mean, np.asarray, "posterior mean of J"),
            (post.std, np.square, "posterior variance of J"),
            (post.acquisition, np.asarray,
             f"acquisition (mean + {_fmt(read_info(f).beta, '.3g')} std)")]
    cols = _snapshots(len(after))

    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(len(rows), len(cols), sharex=True, sharey=True, squeeze=False,
                             figsize=(3.1 * len(cols) + 0.6, 2.6 * len(rows) + 0.4))
    for j, k in enumerate(cols):
        n = int(after[k])
        for i, (surface, transform, label) in enumerate(rows):
            ax = axes[i, j]
            cs = ax.contourf(delay, magnitude, transform(surface[k]), levels=14, cmap="viridis")
            fig.colorbar(cs, ax=ax, fraction=0.046, pad=0.03,
                         ticks=MaxNLocator(5)).ax.tick_params(labelsize=7)
            if evaluated is not None:  # clip_on=False: points on the bounds stay visible
                ax.plot(evaluated.delay_s[:n], evaluated.magnitude_mm[:n], "o", ms=4,
                        color="red", mec="white", mew=0.5, clip_on=False,
                        label="evaluated points")
            ax.plot(*next_point[k], "x", ms=9, mew=2.2, color="orange", clip_on=False,
                    label="next point")
            ax.tick_params(labelsize=7)
            if j == 0:
                ax.set_ylabel(f"{label}\n\nmagnitude [mm]", fontsize=8)
            if i == 0:
                ax.set_title(f"after {n} evaluations", fontsize=9)
            if i == len(rows) - 1:
                ax.set_xlabel("delay [s]", fontsize=8)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="lower center", ncol=2,
               fontsize=8, bbox_to_anchor=(0.5, -0.03), frameon=False)
    return save_figure(fig, out, "fig4_bo_posterior")


def bo_iterations_figure(f: h5py.File, out: Path, first: int = 6) -> list[Path]:
    """Fig. 5 (`fig5_bo_iterations`): ICP (top) and motor position with its reference (bottom) over the first
    `first` iterations. A dashed line marks where each iteration's reference became
    active, labelled with the iteration number; the heartbeat periods that counted
    towards each score are shaded."""
    it = read_table(f, IterationRow)
    if it is None or not len(it.start_s):
        return []
    k = min(first, len(it.start_s))
    t0 = float(it.start_s[0])
    t1 = float(np.nanmax(np.r_[it.start_s[:k], it.end_s[:k]]))
    t0 -= 0.02 * (t1 - t0)
    fig, ax_icp, ax_pos = _signal_figure(f, t0, t1, figsize=(11, 5.2))
    periods = read_table(f, PeriodRow)
    note = " (shaded: periods counted in the score)" if periods is not None else ""
    if periods is not None:
        counted = (periods.counted > 0.5) & (periods.iteration <= it.iteration[k - 1])
        for s, e in zip(periods.start_s[counted], periods.end_s[counted]):
            ax_icp.axvspan(s, e, color="C2", alpha=0.08, lw=0)
    for number, start in zip(it.iteration[:k], it.start_s[:k]):
        for ax in (ax_icp, ax_pos):
            ax.axvline(start, color="k", ls="--", lw=0.8)
        ax_icp.text(start, 1.01, f"{int(number)}", transform=ax_icp.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=8)
    ax_icp.set_title(f"first {k} BO iterations{note}", fontsize=9, pad=14)
    return save_figure(fig, out, "fig5_bo_iterations")


def _rest_part(info) -> tuple[str, float, float, float, float, float]:
    """(label, start, end, mean, peak-to-peak, AMP) of what the final run is compared
    with: the rest beats just before it; a file without them: the initial baseline,
    over its own span."""
    if not math.isnan(info.rest_start_s):
        return ("rest before", info.rest_start_s, info.final_start_s, info.rest_mean_mmHg,
                info.rest_p2p_mmHg, info.rest_amp_mmHg)
    return (f"initial baseline ({_fmt(info.baseline_start_s, '.0f')}-"
            f"{_fmt(info.baseline_end_s, '.0f')} s)", info.baseline_start_s, info.baseline_end_s,
            info.baseline_mean_mmHg, info.baseline_p2p_mmHg, info.baseline_amp_mmHg)


def final_modulation_figure(f: h5py.File, out: Path, before: float = 5.0) -> list[Path]:
    """Fig. 6 (`fig6_final_modulation`): see `draw_final_modulation`; [] before a final run."""
    fig = draw_final_modulation(f, before)
    return [] if fig is None else save_figure(fig, out, "fig6_final_modulation")


def draw_final_modulation(f: h5py.File, before: float = 5.0) -> Any | None:
    """ICP and motor position from `before` seconds ahead of the final phase to its end:
    the end of learning, the motor at rest (shaded grey: the rest beats measured) and
    then driven by the best reference, with the rest and actuated mean (dashed),
    peak-to-peak and AMP annotated, each over the beats it was measured on."""
    info = read_info(f)
    start, end = info.final_start_s, info.final_end_s
    if math.isnan(start) or math.isnan(end):
        return None
    t0 = max(start - before, 0.0)
    fig, ax_icp, _ = _signal_figure(f, t0, end, figsize=(10, 5))
    label, r0, r1, r_mean, r_p2p, r_amp = _rest_part(info)
    shown = not math.isnan(r0) and r0 >= t0 and r1 <= end
    ax_icp.axvspan(start, end, color="C3", alpha=0.07, lw=0)
    if shown:
        ax_icp.axvspan(r0, r1, color="0.5", alpha=0.12, lw=0)
    # a baseline measured outside the window is quoted beside it, not drawn over other beats
    parts = [(label, r0, r1, r_mean, r_p2p, r_amp, "0.3", shown),
             ("actuated", start, end, info.actuated_mean_mmHg, info.actuated_p2p_mmHg,
              info.actuated_amp_mmHg, "C3", True)]
    for text, s, e, mean, p2p, amp, color, inside in parts:
        if inside and not math.isnan(mean):
            ax_icp.hlines(mean, s, e, colors=color, linestyles="--", lw=1.1)
        x = 0.5 * (s + e) if inside else t0
        ax_icp.text(x, 0.97, f"{text}\nmean {_fmt(mean, '.2f')} mmHg\n"
                    f"peak-to-peak {_fmt(p2p, '.2f')} mmHg\nAMP {_fmt(amp, '.2f')} mmHg",
                    transform=ax_icp.get_xaxis_transform(),
                    ha="center" if inside else "left", va="top", fontsize=8, color=color,
                    bbox={"boxstyle": "round", "fc": "white", "ec": color, "alpha": 0.85})
    ax_icp.set_title(f"best reference: delay {_fmt(info.theta_best_delay_s, '.3f')} s, "
                     f"magnitude {_fmt(info.theta_best_magnitude_mm, '.3f')} mm; "
                     f"amplification {_fmt(info.amplification, '.2f')} (peak-to-peak), "
                     f"{_fmt(info.amplification_amp, '.2f')} (AMP)", fontsize=9)
    ax_icp.margins(y=0.35)
    return fig


def table3(f: h5py.File, out: Path) -> list[Path]:
    """Table III as `learning_table.md` and `learning_table.csv`: baseline and actuated
    peak-to-peak ICP, amplification, baseline mean, the largest mean ICP increase
    (absolute and relative), the optimal reference, the number of iterations, those that
    hit the settling cap, the simulated learning time and J_best."""
    a = read_info(f)
    it = read_table(f, IterationRow)
    rows = [
        ("baseline peak-to-peak ICP", "mmHg", a.baseline_p2p_mmHg, ".2f"),
        ("actuated peak-to-peak ICP", "mmHg", a.actuated_p2p_mmHg, ".2f"),
        ("amplification factor", "-", a.amplification, ".2f"),
        ("baseline mean ICP", "mmHg", a.baseline_mean_mmHg, ".2f"),
        ("max. absolute mean ICP increase", "mmHg",
         a.max_mean_increase_pct / 100.0 * a.baseline_mean_mmHg, ".2f"),
        ("max. relative mean ICP increase", "%", a.max_mean_increase_pct, ".1f"),
        ("baseline AMP (first harmonic)", "mmHg", a.baseline_amp_mmHg, ".3f"),
        ("actuated AMP", "mmHg", a.actuated_amp_mmHg, ".3f"),
        ("amplification factor (AMP)", "-", a.amplification_amp, ".2f"),
        ("actuated P2/P1", "-", a.actuated_p2_p1, ".2f"),
        ("rest mean ICP before the final run", "mmHg", a.rest_mean_mmHg, ".2f"),
        ("max. relative mean ICP increase against that rest", "%", a.max_mean_increase_vs_rest_pct, ".1f"),
        ("optimal reference delay", "s", a.theta_best_delay_s, ".3f"),
        ("optimal reference magnitude", "mm", a.theta_best_magnitude_mm, ".3f"),
        ("iterations", "-", len(it.iteration) if it is not None else 0, "d"),
        ("iterations that hit the settling cap", "-",
         int(np.sum(it.settled < 0.5)) if it is not None else 0, "d"),
        ("learning time (simulated, first theta to last score)", "s",
         float(np.nanmax(it.end_s) - it.start_s[0]) if it is not None and len(it.start_s)
         else math.nan, ".0f"),
        ("J_best", "-", a.J_best, ".4g"),
    ]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md, csv = out / "learning_table.md", out / "learning_table.csv"
    md.write_text("| quantity | value |\n|---|---:|\n" + "".join(
        f"| {q}{'' if unit == '-' else f' [{unit}]'} | {_fmt(v, spec)} |\n"
        for q, unit, v, spec in rows))
    with csv.open("w", newline="") as stream:
        writer = _csv.writer(stream, lineterminator="\n")
        writer.writerow(["quantity", "unit", "value"])
        writer.writerows([q, unit, "" if math.isnan(v) else v] for q, unit, v, _ in rows)
    return [md, csv]


def switch_dips(f: h5py.File, after_s: float = 5.0, beats: int = 2) -> dict[str, float]:
    """The lowest true piston position from `after_s` on in the first `beats` beats after
    each change of the pulse (a new theta, the rest phase, the final run) and elsewhere;
    NaN where there is no such sample."""
    it, per, info = read_table(f, IterationRow), read_table(f, PeriodRow), read_info(f)
    traces = f["traces"]
    channel = roles_of(f).get("position")
    if it is None or per is None or channel not in traces or not len(per.start_s):
        return {"at_switches_mm": math.nan, "elsewhere_mm": math.nan}
    n = min(len(traces["time"]), len(traces[channel]))
    t, y = traces["time"][:n], traces[channel][:n]
    rr = float(np.median(per.end_s - per.start_s))
    changes = list(it.start_s) + [float(np.nanmax(it.end_s)), info.final_start_s]
    near = np.zeros(n, dtype=bool)
    for c in changes:
        if not math.isnan(c):
            near |= (t >= c - 1e-9) & (t < c + beats * rr)
    late = t >= after_s - 1e-9

    def lowest(mask):
        return float(np.min(y[mask])) if mask.any() else math.nan

    return {"at_switches_mm": lowest(late & near), "elsewhere_mm": lowest(late & ~near)}


def learning_figures(f: h5py.File, out: Path) -> list[Path]:
    """All learning figures and Table III; [] for a run without /learning/iterations."""
    if not has_learning(f):
        return []
    out = Path(out)
    return (learning_curve_figure(f, out) + bo_posterior_figure(f, out) + bo_iterations_figure(f, out)
            + final_modulation_figure(f, out) + table3(f, out) + contextual_figure(f, out)
            + safe_set_figure(f, out))


def _iteration_rates(f: h5py.File) -> np.ndarray | None:
    """The heart rate [BPM] each iteration's J was scored at: 60 / mean RR of its
    counted beats (NaN for an iteration without any)."""
    it, periods = read_table(f, IterationRow), read_table(f, PeriodRow)
    if it is None or periods is None:
        return None
    rr = periods.end_s - periods.start_s
    out = np.full(len(it.iteration), np.nan)
    for i, number in enumerate(it.iteration):
        sel = (periods.iteration == number) & (periods.counted > 0.5)
        if sel.any():
            out[i] = 60.0 / float(np.mean(rr[sel]))
    return out


def _stage_tick(entry: dict, stages: list[dict]) -> str:
    """A stage's tick label: its label and what it learnt, from the schedule (not from
    the label's wording): trained with n iterations, n extra iterations, or unseen."""
    st = next((s for s in stages if s["label"] == entry["label"]), {})
    n, extra = st.get("iterations", 0), st.get("extra_iterations", 0)
    what = (f"trained, {n} it." if n else f"{extra} extra it." if extra else "unseen, 0 it.")
    return f"{entry['label']}\n({what})"


def contextual_figure(f: h5py.File, out: Path) -> list[Path]:
    """Learning over heart rates, from /learning/evaluation and the iterations."""
    import json

    from .schedule import PASSES, EvaluationRow, evaluation_entries

    rows = read_table(f, EvaluationRow)
    if rows is None or not len(rows.stage):
        return []
    stages = json.loads(f[EvaluationRow.PATH].attrs["stages"])
    entries = evaluation_entries(rows, stages)
    it, rates = read_table(f, IterationRow), _iteration_rates(f)
    plt = pyplot()
    fig, (ax_j, ax_th, ax_e) = plt.subplots(1, 3, figsize=(15, 4.2))
    if it is not None and rates is not None:
        sc = ax_j.scatter(rates, it.J, c=it.magnitude_mm, cmap="viridis", s=28, edgecolors="k",
                          linewidths=0.4)
        fig.colorbar(sc, ax=ax_j, label="magnitude [mm]")
    ax_j.set(xlabel="heart rate [BPM] (of the counted beats)", ylabel="J",
             title="J of each iteration against heart rate")
    ctx = rows.kind == PASSES.index("contextual")
    fixed = rows.kind == PASSES.index("fixed")
    ax_th.plot(rows.heart_rate_bpm[ctx], rows.magnitude_mm[ctx], "o", ms=4, color="C0",
               label="recommended magnitude [mm]")
    ax_th.plot(rows.heart_rate_bpm[ctx], 10 * rows.delay_s[ctx], "s", ms=4, color="C1",
               label="recommended delay [10^-1 s]")
    if fixed.any():
        ax_th.axhline(rows.magnitude_mm[fixed][0], color="C0", ls="--", lw=1,
                      label="theta* of the first stage")
        ax_th.axhline(10 * rows.delay_s[fixed][0], color="C1", ls="--", lw=1)
    ax_th.set(xlabel="heart rate [BPM] (of the beat)", title="recommended theta against heart rate")
    ax_th.legend(fontsize=7)
    x = np.arange(len(entries))
    ax_e.axhspan(1.9, 2.1, color="C2", alpha=0.12, lw=0, label="2.0 +- 0.1")
    ax_e.bar(x - 0.2, [e["amplification"] for e in entries], 0.4, label="contextual")
    ax_e.bar(x + 0.2, [e.get("non_contextual_amplification", np.nan) for e in entries], 0.4,
             label="theta* of the first stage")
    for i, e in enumerate(entries):
        for dx, key in ((-0.2, "max_mean_increase_pct"), (0.2, "non_contextual_max_mean_increase_pct")):
            ax_e.text(i + dx, 0.05, f"{e.get(key, np.nan):.2f} %", ha="center", va="bottom",
                      fontsize=7, color="w", rotation=90)
    ax_e.set_ylim(0.0, 2.3)  # from 0: bar heights compare as amplifications
    ax_e.set_xticks(x, [_stage_tick(e, stages) for e in entries], rotation=20, fontsize=7)
    ax_e.set(ylabel="amplification", title="per stage (numbers: max mean rise)")
    ax_e.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return save_figure(fig, out, "contextual_learning")


def safe_set_figure(f: h5py.File, out: Path) -> list[Path]:
    """The safe set of safe BO (cells where the stored acquisition is finite) after each
    snapshot: its share of the box over iterations, and its outline at a few snapshots
    with the points evaluated so far. Nothing for a learner without a safe set."""
    snapshots = read_posterior(f)
    if snapshots is None:
        return []
    delay, magnitude, snap, post = snapshots
    safe = np.isfinite(np.asarray(post.acquisition))
    if safe.all():
        return []
    after = snap.after_iteration.astype(int)
    evaluated = read_table(f, IterationRow)
    plt = pyplot()
    fig, (ax_a, ax_s) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax_a.plot(after, 100.0 * safe.reshape(len(after), -1).mean(axis=1), "o-")
    ax_a.set(xlabel="evaluations", ylabel="safe set [% of the box]", title="safe set growing")
    cols = _snapshots(len(after))
    for j, k in enumerate(cols):
        ax_s.contour(delay, magnitude, safe[k].astype(float), levels=[0.5],
                     colors=[pyplot().cm.viridis(j / max(len(cols) - 1, 1))])
        ax_s.plot([], [], color=pyplot().cm.viridis(j / max(len(cols) - 1, 1)),
                  label=f"after {after[k]}")
    if evaluated is not None:
        ax_s.plot(evaluated.delay_s, evaluated.magnitude_mm, "o", ms=4, color="red",
                  mec="white", mew=0.5, label="evaluated points")
    ax_s.set(xlabel="delay [s]", ylabel="magnitude [mm]", title="safe set outline")
    ax_s.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out, "safe_set")
