"""Robustness maps of the bench: NRMSE of PID / MPC / offset-free MPC and the learnt
amplification against each non-ideality's value, one panel per non-ideality, from an
`icpwb batch` index.

    icpwb batch scenarios/bench/robustness_*.yaml --jobs 2 --out runs/robustness
    python scripts/robustness_map.py runs/robustness [--out docs/img/robustness_map.png]

Run names are `robustness_<group>-<controller>-<non-ideality>=<value>` (or `-ideal`), as
the batch scenarios label their points; runs of `robustness_learning_*` give the
amplification (right axis), the others the NRMSE (left axis, log). Each panel starts at
the ideal run (value 0). Prints the table it plots.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

CONTROLLERS = ("pid", "mpc", "offset_free_mpc")
AMP = "amplification"  # the series of the learning runs
NAME = re.compile(r"^robustness_\w+?-(pid|mpc|offset_free_mpc)-(ideal|(\w+)=([-\w.+]+))$")
PANELS = {"stribeck": "Stribeck excess F_stribeck [N]", "lag": "current-loop lag tau_current [s]",
          "backlash": "spindle backlash [mm]", "encoder": "encoder step q_encoder [mm]",
          "hyst": "balloon hysteresis P_hyst [mmHg]", "leak": "leak G_leak [ml/(s.mmHg)]",
          "jitter": "sampling jitter [s]", "delay": "computation delay [ticks]"}


def read_index(folder: Path) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """{non-ideality: {controller or AMP: [(value, NRMSE % or amplification), ...]}} from
    batch.json; the ideal runs (value 0) join every panel."""
    runs = json.loads((folder / "batch.json").read_text())["runs"]
    points: dict[str, dict[str, list]] = {p: {c: [] for c in CONTROLLERS + (AMP,)} for p in PANELS}
    ideal: dict[str, float] = {}
    for row in runs:
        label = row.get("label") or ""
        m = NAME.match(label)
        series, metric = (AMP, "amplification") if label.startswith("robustness_learning_") else (None, "nrmse_pct")
        if not m or row.get("status") != "complete" or row.get(metric) is None:
            continue
        ctrl, _, what, value = m.groups()
        series = series or ctrl
        if what is None:
            ideal[series] = row[metric]
        elif what in points:
            points[what][series].append((float(value), row[metric]))
    for panel in points.values():
        for ctrl, pts in panel.items():
            if pts and ctrl in ideal:
                pts.append((0.0, ideal[ctrl]))
            pts.sort()
    return {p: v for p, v in points.items() if any(v.values())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, help="the batch's output folder (batch.json)")
    ap.add_argument("--out", type=Path, default=Path("docs/img/robustness_map.png"))
    args = ap.parse_args(argv)
    if not (args.folder / "batch.json").is_file():
        print(f"robustness_map: no batch.json in {args.folder}", file=sys.stderr)
        return 2
    data = read_index(args.folder)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 4
    rows = (len(data) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
    for ax, (what, panel) in zip(axes.flat, data.items()):
        for ctrl, pts in panel.items():
            if pts:
                print(f"{what:9s} {ctrl:16s} " + "  ".join(f"{v:g}: {e:.3g}" for v, e in pts))
            if pts and ctrl != AMP:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=ctrl)
        if panel[AMP]:
            right = ax.twinx()
            right.plot([p[0] for p in panel[AMP]], [p[1] for p in panel[AMP]], "k^--", label="learnt amplification")
            right.set_ylabel("amplification (90 BPM learning)")
            right.set_ylim(0.0, 2.5)
        ax.set_xlabel(PANELS[what])
        ax.set_ylabel("NRMSE [%]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(data):]:
        ax.axis("off")
    handles = [h for ax in fig.axes for h in ax.get_legend_handles_labels()[0]]
    labels = [lab for ax in fig.axes for lab in ax.get_legend_handles_labels()[1]]
    unique = dict(zip(labels, handles))
    axes.flat[0].legend(unique.values(), unique.keys(), fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
