"""`icpwb report RUN.h5`: figures (PNG and PDF) and tables (Markdown and CSV) of a run."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .metrics import beat_table
from .recorder import open_run


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: Path, stem: str) -> list[Path]:
    paths = [out / f"{stem}.png", out / f"{stem}.pdf"]
    for p in paths:
        fig.savefig(p, dpi=130, bbox_inches="tight")
    return paths


def traces_figure(f, out: Path) -> list[Path]:
    """All recorded plant traces against time, one panel each."""
    plt = _plt()
    tr = f["traces"]
    time = tr["time"][:]
    names = [n for n in tr if n != "time"]
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(10, 1.6 * len(names) + 0.6),
                             squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        ax.plot(time, tr[name][:], lw=0.8)
        unit = tr[name].attrs.get("unit", "")
        ax.set_ylabel(f"{name}\n[{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{f.attrs.get('scenario_name', '')}: {f.attrs.get('status', '')}")
    paths = _save(fig, out, "traces")
    plt.close(fig)
    return paths


def beats_tables(f, out: Path) -> list[Path]:
    table = beat_table(f)
    if table is None or not table["amp"].size:
        return []
    csv = out / "beats.csv"
    md = out / "beats.md"
    rows = list(zip(table["start_s"], table["mean"], table["amp"]))
    csv.write_text("beat,start_s,icp_mean_mmHg,icp_amp_mmHg\n" +
                   "".join(f"{i},{s:.4f},{m:.4f},{a:.4f}\n" for i, (s, m, a) in enumerate(rows)))
    lines = ["| beat | start [s] | mean ICP [mmHg] | peak-to-peak [mmHg] |", "|---:|---:|---:|---:|"]
    lines += [f"| {i} | {s:.3f} | {m:.3f} | {a:.3f} |" for i, (s, m, a) in enumerate(rows)]
    lines += ["", f"mean over {len(rows)} beats: {np.mean(table['mean']):.3f} mmHg, "
                  f"peak-to-peak {np.mean(table['amp']):.3f} mmHg"]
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
    for k, v in (s.get("controller_timing_us") or {}).items():
        rows.append((f"controller tick {k} [us]", v))
    for block in ("tracking", "icp", "learning"):
        for k, v in (s.get(block) or {}).items():
            if not isinstance(v, (dict, list)):
                rows.append((f"{block}.{k}", v))
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    md = out / "summary.md"
    md.write_text("| quantity | value |\n|---|---|\n" +
                  "".join(f"| {k} | {fmt(v)} |\n" for k, v in rows))
    return [md]


FIGURES = [traces_figure]  # later layers append their own (tracking, learning)


def make_report(run: Path, out: Path | None = None) -> list[Path]:
    run = Path(run)
    if not run.is_file():
        raise FileNotFoundError(f"{run}: no such run file")
    out = Path(out) if out else run.parent / "report"
    out.mkdir(parents=True, exist_ok=True)
    made: list[Path] = []
    with open_run(run) as f:
        if "traces" not in f or "time" not in f["traces"]:
            raise ValueError(f"{run}: not a workbench run file (no /traces/time)")
        for fig in FIGURES:
            made += fig(f, out)
        made += beats_tables(f, out)
    made += summary_table(run, out)
    return made
