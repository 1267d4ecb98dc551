"""Robustness maps of the bench: NRMSE of PID / MPC / offset-free MPC against each
non-ideality's value, one panel per non-ideality, from an `icpwb batch` index.

    icpwb batch scenarios/bench/robustness_motor.yaml scenarios/bench/robustness_balloon.yaml \\
        scenarios/bench/robustness_timing.yaml --jobs 2 --out runs/robustness
    python scripts/robustness_map.py runs/robustness [--out docs/img/robustness_map.png]

Run names are `robustness_<group>-<controller>-<non-ideality>=<value>` (or `-ideal`), as
the batch scenarios label their points; each panel starts at the ideal run (value 0).
Prints the table it plots.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

CONTROLLERS = ("pid", "mpc", "offset_free_mpc")
NAME = re.compile(r"^robustness_\w+?-(pid|mpc|offset_free_mpc)-(ideal|(\w+)=([-\w.+]+))$")
PANELS = {"stribeck": "Stribeck excess F_stribeck [N]", "lag": "current-loop lag tau_current [s]",
          "backlash": "spindle backlash [mm]", "encoder": "encoder step q_encoder [mm]",
          "hyst": "balloon hysteresis P_hyst [mmHg]", "leak": "leak G_leak [ml/(s.mmHg)]",
          "jitter": "sampling jitter [s]", "delay": "computation delay [ticks]"}


def read_index(folder: Path) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """{non-ideality: {controller: [(value, nrmse_pct), ...]}} from batch.json; the ideal
    runs (value 0) join every panel."""
    runs = json.loads((folder / "batch.json").read_text())["runs"]
    points: dict[str, dict[str, list]] = {p: {c: [] for c in CONTROLLERS} for p in PANELS}
    ideal: dict[str, float] = {}
    for row in runs:
        m = NAME.match(row.get("label") or "")
        if not m or row.get("status") != "complete" or row.get("nrmse_pct") is None:
            continue
        ctrl, _, what, value = m.groups()
        if what is None:
            ideal[ctrl] = row["nrmse_pct"]
        elif what in points:
            points[what][ctrl].append((float(value), row["nrmse_pct"]))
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
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=ctrl)
                print(f"{what:9s} {ctrl:16s} " + "  ".join(f"{v:g}: {e:.2f}" for v, e in pts))
        ax.set_xlabel(PANELS[what])
        ax.set_ylabel("NRMSE [%]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(data):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
