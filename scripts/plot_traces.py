"""Plot recorded traces of one run file, one panel per channel, units on the y labels.

    python scripts/plot_traces.py RUN.h5 [--channels icp ecg] [--t0 2] [--t1 8]
                                         [--out traces.png]

Channels are those under /traces (default: all of them). Without --out the figure is
written next to the run file as <run>_traces.png.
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
from _runfile import RunFileError, channel, channels, open_run, read_trace, run_status  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="run file (run.h5)")
    p.add_argument("--channels", nargs="+", metavar="CH",
                   help="channels or roles (icp, position, ...) to plot (default: all)")
    p.add_argument("--t0", type=float, help="start of the time window [s]")
    p.add_argument("--t1", type=float, help="end of the time window [s]")
    p.add_argument("--out", type=Path, help="output PNG (default: <run>_traces.png beside the run file)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = args.out or args.run.with_name(f"{args.run.stem}_traces.png")
    try:
        f = open_run(args.run)
    except (OSError, RunFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    with f:
        names = [channel(f, c) for c in args.channels] if args.channels else channels(f)
        missing = [c for c in names if c not in channels(f)]
        if missing or not names:
            print(f"error: unknown channel(s) {', '.join(missing) or '(none recorded)'}; "
                  f"recorded: {', '.join(channels(f))}", file=sys.stderr)
            return 2
        fig, axes = plt.subplots(len(names), 1, sharex=True, squeeze=False,
                                 figsize=(9, 1.2 + 1.8 * len(names)))
        for ax, name in zip(axes[:, 0], names):
            t, y, unit = read_trace(f, name)
            keep = np.ones(t.shape, dtype=bool)
            if args.t0 is not None:
                keep &= t >= args.t0
            if args.t1 is not None:
                keep &= t <= args.t1
            if not keep.any():
                print(f"error: no samples of {name} in the window", file=sys.stderr)
                return 2
            ax.plot(t[keep], y[keep], lw=0.8)
            ax.set_ylabel(f"{name} [{unit}]" if unit else name, fontsize=8)
            ax.grid(alpha=0.3)
        axes[-1, 0].set_xlabel("time [s]")
        fig.suptitle(f"{args.run} ({run_status(f)})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
