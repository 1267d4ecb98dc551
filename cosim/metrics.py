"""Metrics computed from what a run recorded (never from the master's private state)."""
from __future__ import annotations

import numpy as np
from scipy.signal import find_peaks


def percentiles_us(samples: np.ndarray) -> dict:
    if samples.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(samples, 50)), "p99": float(np.percentile(samples, 99)),
            "max": float(samples.max()), "n": int(samples.size)}


def count_outside(x: np.ndarray, lo: float | None, hi: float | None) -> int:
    bad = np.zeros(x.shape, dtype=bool)
    if lo is not None:
        bad |= x < lo
    if hi is not None:
        bad |= x > hi
    return int(np.count_nonzero(bad))


def r_peaks(time: np.ndarray, ecg: np.ndarray, min_rr_s: float = 0.3) -> np.ndarray:
    """Offline R-peak times of a recorded ECG (for per-beat tables, not for control)."""
    if ecg.size < 3 or not np.isfinite(ecg).all() or np.ptp(ecg) == 0:
        return np.empty(0)
    dt = float(np.median(np.diff(time)))
    peaks, _ = find_peaks(ecg, height=ecg.min() + 0.6 * np.ptp(ecg),
                          distance=max(1, int(min_rr_s / dt)))
    return time[peaks]


def per_beat(time: np.ndarray, x: np.ndarray, beats: np.ndarray) -> dict[str, np.ndarray]:
    """Mean and peak-to-peak of x between consecutive beat times."""
    starts, means, amps = [], [], []
    for a, b in zip(beats[:-1], beats[1:]):
        m = (time >= a) & (time < b)
        if m.any():
            starts.append(a)
            means.append(x[m].mean())
            amps.append(np.ptp(x[m]))
    return {"start_s": np.array(starts), "mean": np.array(means), "amp": np.array(amps)}


def nrmse_pct(reference: np.ndarray, output: np.ndarray) -> float:
    """Root-mean-square tracking error normalised by the reference's range, in percent."""
    span = np.ptp(reference)
    return float(100.0 * np.sqrt(np.mean((reference - output) ** 2)) / span) if span else float("nan")


def mate(reference: np.ndarray, output: np.ndarray) -> float:
    """Maximum absolute tracking error."""
    return float(np.max(np.abs(reference - output)))


def summarise(f, loaded, limits: dict, wall_time_s: float) -> dict:
    """The summary.json blocks that every run has, from an open run file."""
    traces = f["traces"]
    time = traces["time"][:]
    sim = float(time[-1]) if time.size else 0.0
    out = {"sim_time_s": sim, "real_time_factor": sim / wall_time_s if wall_time_s > 0 else None}
    ctl = f["controller"]
    out["controller_timing_us"] = percentiles_us(ctl["time_us"][:] if "time_us" in ctl else np.empty(0))
    violations = {"position": None, "velocity": None, "current": None}
    for key, lim in limits.items():
        if lim.channel in traces:
            violations[key] = count_outside(traces[lim.channel][:], lim.min, lim.max)
        else:
            violations[key] = None  # not part of this plant
    out["constraint_violations"] = violations
    icp = {}
    icp_ch = next((c for c in traces if c.endswith(".icp")), None)
    ecg_ch = next((c for c in traces if c.endswith(".ecg")), None)
    if icp_ch:
        p = traces[icp_ch][:]
        icp = {"channel": icp_ch, "mean_mmHg": float(p.mean()), "min_mmHg": float(p.min()),
               "max_mmHg": float(p.max())}
        if ecg_ch:
            beats = r_peaks(time, traces[ecg_ch][:])
            table = per_beat(time, p, beats)
            if table["amp"].size:
                icp["beats"] = int(table["amp"].size)
                icp["beat_mean_mmHg"] = float(table["mean"].mean())
                icp["beat_amp_mmHg"] = float(table["amp"].mean())
    out["icp"] = icp
    out["tracking"] = tracking_block(f)
    out["learning"] = {}
    return out


def tracking_block(f) -> dict:
    """NRMSE and MATE of the motor position against the controller's reference, at the
    controller ticks over the whole run (the paper's definitions, true position)."""
    ctl, tr = f["controller"], f["traces"]
    if "reference_mm" not in ctl or "time" not in ctl:
        return {}
    act = next((c for c in tr if c.endswith(".position")), None)
    if act is None:
        return {}
    t_ctl, r = ctl["time"][:], ctl["reference_mm"][:]
    t_tr, y = tr["time"][:], tr[act][:]
    n = min(len(t_ctl), len(r))
    idx = np.searchsorted(t_tr, t_ctl[:n] - 1e-9)
    ok = idx < len(y)
    r, y = r[:n][ok], y[idx[ok]]
    if r.size < 2:
        return {}
    return {"nrmse_pct": nrmse_pct(r, y), "mate_mm": mate(r, y), "samples": int(r.size),
            "channel": act}


def beat_table(f) -> dict[str, np.ndarray] | None:
    """Per-beat ICP table of a run file, from its recorded ECG and ICP."""
    traces = f["traces"]
    icp_ch = next((c for c in traces if c.endswith(".icp")), None)
    ecg_ch = next((c for c in traces if c.endswith(".ecg")), None)
    if not (icp_ch and ecg_ch):
        return None
    time = traces["time"][:]
    return per_beat(time, traces[icp_ch][:], r_peaks(time, traces[ecg_ch][:]))
