"""Print the per-beat ICP table of a run file: beat, start, mean ICP and peak-to-peak.

    python scripts/beat_table.py RUN.h5 [--csv beats.csv]

The table comes from /beats when the run file has one. Otherwise it is computed from the
recorded ICP and ECG (the channels ending in .icp and .ecg): R peaks are the local maxima
of the ECG above 60 % of its range, at least 0.3 s apart, and a beat runs from one R peak
to the next.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runfile import RunFileError, channels, open_run, read_trace, roles  # noqa: E402


def r_peaks(time: np.ndarray, ecg: np.ndarray, min_rr_s: float = 0.3,
            height_frac: float = 0.6) -> np.ndarray:
    """Times of the ECG's local maxima above min + height_frac * range, min_rr_s apart
    (higher peaks win; a flat top counts once, at its middle sample)."""
    if ecg.size < 3 or not np.isfinite(ecg).all() or np.ptp(ecg) == 0:
        return np.empty(0)
    starts = np.flatnonzero(np.r_[True, np.diff(ecg) != 0])  # runs of equal samples
    ends = np.r_[starts[1:], ecg.size] - 1
    v = ecg[starts]
    top = np.flatnonzero((v[1:-1] > v[:-2]) & (v[1:-1] > v[2:])) + 1
    cand = (starts[top] + ends[top]) // 2
    cand = cand[ecg[cand] >= ecg.min() + height_frac * np.ptp(ecg)]
    keep = np.ones(cand.size, dtype=bool)
    for k in np.argsort(-ecg[cand], kind="stable"):
        if keep[k]:
            near = np.abs(time[cand] - time[cand[k]]) < min_rr_s
            near[k] = False
            keep &= ~near
    return time[cand[keep]]


def per_beat(time: np.ndarray, x: np.ndarray, beats: np.ndarray) -> dict[str, np.ndarray]:
    """Mean and peak-to-peak of x over [beat k, beat k+1)."""
    rows = []
    for a, b in zip(beats[:-1], beats[1:]):
        seg = x[np.searchsorted(time, a, "left"):np.searchsorted(time, b, "left")]
        if seg.size:
            rows.append((a, seg.mean(), np.ptp(seg)))
    table = np.array(rows, dtype=float).reshape(-1, 3)
    return {"start_s": table[:, 0], "mean": table[:, 1], "p2p": table[:, 2]}


def load_table(f: h5py.File) -> tuple[dict[str, np.ndarray], str]:
    """The per-beat table and where it came from."""
    beats = f.get("beats")
    if beats is not None and all(k in beats for k in ("start_s", "mean", "p2p")) \
            and beats["start_s"].shape[0] > 0:
        n = min(beats[k].shape[0] for k in ("start_s", "mean", "p2p"))
        return {k: beats[k][:n] for k in ("start_s", "mean", "p2p")}, "/beats"
    names = channels(f)
    icp, ecg = roles(f).get("icp"), roles(f).get("ecg")
    if icp not in names or ecg not in names:
        raise KeyError(f"no /beats table and no recorded icp and ecg roles to compute one from "
                       f"(roles: {roles(f) or 'none recorded'})")
    t, p, _ = read_trace(f, icp)
    te, e, _ = read_trace(f, ecg)
    n = min(t.size, te.size)
    return per_beat(t[:n], p[:n], r_peaks(t[:n], e[:n])), f"computed from {icp} and {ecg}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="run file (run.h5)")
    p.add_argument("--csv", type=Path, metavar="FILE", help="also write the table as CSV")
    args = p.parse_args(argv)
    try:
        with open_run(args.run) as f:
            table, source = load_table(f)
    except (OSError, KeyError, RunFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    rows = list(zip(table["start_s"], table["mean"], table["p2p"]))
    print(f"# {args.run}: {len(rows)} beats, {source}")
    print(f"{'beat':>5} {'start_s':>9} {'mean_mmHg':>10} {'p2p_mmHg':>9}")
    for i, (start, mean, amp) in enumerate(rows, 1):
        print(f"{i:5d} {start:9.3f} {mean:10.4f} {amp:9.4f}")
    if rows:
        print(f"mean over {len(rows)} beats: ICP {np.mean(table['mean']):.4f} mmHg, "
              f"peak-to-peak {np.mean(table['p2p']):.4f} mmHg")
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["beat", "start_s", "mean_mmHg", "p2p_mmHg"])
            w.writerows((i, repr(float(s)), repr(float(m)), repr(float(a)))
                        for i, (s, m, a) in enumerate(rows, 1))
        print(f"wrote {args.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
