"""The cost's trade-off curve: final amplification against mean rise, one point per lambda.

    icpwb batch scenarios/lambda_tradeoff_90bpm.yaml
    python scripts/lambda_tradeoff.py runs/lambda_tradeoff_90bpm --out runs/lambda_tradeoff_90bpm

Reads the batch folder's batch.csv (swept `learning.cost_lambda`, and `seed` if swept),
prints a markdown table (per lambda: median and range over the seeds of the final
amplification A and the max mean rise r [%], and the median score -(A - 2)^2 - lambda r^2)
and draws `lambda_tradeoff.png`. The dashed line is the optimum of the same cost on a
phantom whose mean rises in proportion to the added amplitude, r = k (A - 1), with k the
median r / (A - 1) of the lambda = 0 runs: A*(lambda) = (2 + lambda k^2) / (1 + lambda k^2).
Needs numpy and matplotlib only.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

KEY = "learning.cost_lambda"


def read_batch(folder: Path) -> dict[float, list[tuple[float, float]]]:
    """lambda -> [(amplification, max mean rise %), ...] of the complete runs."""
    path = folder / "batch.csv"
    if not path.is_file():
        raise SystemExit(f"{path}: no batch.csv (run icpwb batch first)")
    out: dict[float, list[tuple[float, float]]] = {}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            if KEY not in row:
                raise SystemExit(f"{path}: no column {KEY} (not a lambda sweep)")
            if row["status"] != "complete" or not row["amplification"]:
                continue
            out.setdefault(float(row[KEY]), []).append(
                (float(row["amplification"]), float(row["max_mean_increase_pct"])))
    if not out:
        raise SystemExit(f"{path}: no complete learning run")
    return dict(sorted(out.items()))


def proportional_optimum(lam: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """(A*, r*) maximising -(A - 2)^2 - lam r^2 subject to r = k (A - 1)."""
    a = (2.0 + lam * k * k) / (1.0 + lam * k * k)
    return a, k * (a - 1.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("batch", type=Path, help="the batch output folder (has batch.csv)")
    ap.add_argument("--out", type=Path, default=None, help="folder for lambda_tradeoff.png")
    args = ap.parse_args(argv)
    data = read_batch(args.batch)
    print("| lambda | runs | amplification (min / median / max) | max mean rise [%] (min / median / max) "
          "| score -(A-2)^2 - lambda r^2, median |")
    print("|---:|---:|---|---|---:|")
    med = {}
    for lam, pts in data.items():
        a, r = np.array(pts).T
        score = -(a - 2.0) ** 2 - lam * r ** 2
        med[lam] = (float(np.median(a)), float(np.median(r)))
        print(f"| {lam:g} | {len(a)} | {a.min():.3f} / {np.median(a):.3f} / {a.max():.3f} "
              f"| {r.min():.2f} / {np.median(r):.2f} / {r.max():.2f} | {np.median(score):+.3f} |")
    if 0.0 in data:
        a0, r0 = np.array(data[0.0]).T
        k = float(np.median(r0 / (a0 - 1.0)))
        print(f"\nk = median r / (A - 1) at lambda = 0: {k:.3f} % per unit of amplification")
    else:
        k = None
    if args.out is None:
        return 0
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    cmap = plt.get_cmap("viridis")
    lams = list(data)
    for i, lam in enumerate(lams):
        a, r = np.array(data[lam]).T
        c = cmap(i / max(len(lams) - 1, 1))
        ax.plot(r, a, "o", color=c, alpha=0.35, ms=4)
        ax.plot(*med[lam][::-1], "D", color=c, ms=8, mec="k", label=f"lambda = {lam:g}")
    ax.plot([m[1] for m in med.values()], [m[0] for m in med.values()], "-", color="0.4", lw=1)
    if k is not None:
        grid = np.geomspace(1e-3, 1e2, 200)
        a_star, r_star = proportional_optimum(grid, k)
        ax.plot(r_star, a_star, "--", color="C3", lw=1,
                label=f"optimum if r = {k:.2f} (A - 1)")
    ax.axhspan(1.9, 2.1, color="C2", alpha=0.12, lw=0, label="2.0 +- 0.1")
    ax.set(xlabel="max mean rise in the final run [% of the baseline mean]",
           ylabel="amplification (peak-to-peak)", xlim=(0, None), ylim=(1.0, 2.15),
           title="J = -(A - 2)^2 - lambda r^2 (energy: mean_rise), 90 BPM")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "lambda_tradeoff.png"
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
