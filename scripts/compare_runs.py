"""Overlay one channel of several run files and compare them with the first one.

    python scripts/compare_runs.py RUN1.h5 RUN2.h5 [...] [--channel icp] [--out compare.png]

Prints, per run: status, seed, mean/min/max of the channel, and the largest absolute
difference to the first run on their common time base (the first run's samples inside
the time span both runs cover; the other run is interpolated there unless its samples
are the same). The figure has the overlay on top and the differences below.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runfile import RunFileError, channel, open_run, read_trace, run_seed, run_status  # noqa: E402


def difference(t_ref: np.ndarray, y_ref: np.ndarray, t: np.ndarray,
               y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(time, y - y_ref) on the reference samples inside both runs' time span."""
    if t_ref.size == 0 or t.size == 0:
        return np.empty(0), np.empty(0)
    m = (t_ref >= max(t_ref[0], t[0])) & (t_ref <= min(t_ref[-1], t[-1]))
    tc = t_ref[m]
    j = np.searchsorted(t, tc[0]) if tc.size else 0
    if tc.size and np.array_equal(t[j:j + tc.size], tc):
        return tc, y[j:j + tc.size] - y_ref[m]
    return tc, np.interp(tc, t, y) - y_ref[m]


def fmt(x: float | None) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.6g}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN.h5", help="two or more run files")
    p.add_argument("--channel", default="icp",
                   help="channel under /traces, or a role of the run (default: %(default)s)")
    p.add_argument("--out", type=Path, default=Path("compare.png"), help="output PNG (default: %(default)s)")
    args = p.parse_args(argv)
    if len(args.runs) < 2:
        p.error("give at least two run files")

    data = []  # (path, status, seed, time, values, unit) per run
    for path in args.runs:
        try:
            with open_run(path) as f:
                data.append((path, run_status(f), run_seed(f), *read_trace(f, channel(f, args.channel))))
        except RunFileError as exc:  # its message names the file
            print(f"error: {exc}", file=sys.stderr)
            return 1
        except (OSError, KeyError) as exc:
            print(f"error: {path}: {exc}", file=sys.stderr)
            return 1

    _, _, _, t_ref, y_ref, unit = data[0]
    fig, (ax, ax_d) = plt.subplots(2, 1, sharex=True, figsize=(9, 6), height_ratios=[2, 1])
    print(f"channel {args.channel} [{unit}]; max|diff| is to run 0")
    print(f"{'run':>3} {'status':<11} {'seed':>5} {'mean':>11} {'min':>11} {'max':>11} "
          f"{'max|diff|':>11}  file")
    for i, (path, status, seed, t, y, _) in enumerate(data):
        stats = (y.mean(), y.min(), y.max()) if y.size else (None, None, None)
        tc, d = difference(t_ref, y_ref, t, y)
        dmax = float(np.max(np.abs(d))) if d.size else None
        print(f"{i:>3} {status:<11} {str(seed):>5} {fmt(stats[0]):>11} {fmt(stats[1]):>11} "
              f"{fmt(stats[2]):>11} {fmt(dmax):>11}  {path}")
        label = f"{i}: {path.parent.name or path.name} (seed {seed}, {status})"
        ax.plot(t, y, lw=0.9, ls=("-", "--", ":", "-.")[i % 4], label=label)
        if i:
            ax_d.plot(tc, d, lw=0.8, label=f"{i} - 0")
    ax.set_ylabel(f"{args.channel} [{unit}]" if unit else args.channel)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax_d.set_ylabel(f"difference [{unit}]" if unit else "difference")
    ax_d.set_xlabel("time [s]")
    ax_d.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
