"""Metrics computed from what a run recorded (never from the master's private state)."""
from __future__ import annotations

import numpy as np

from .beats import per_beat, r_peaks
from .waveform import waveform_fields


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


def nrmse_pct(reference: np.ndarray, output: np.ndarray, span: float | None = None) -> float:
    """Root-mean-square tracking error in percent of `span` (default: the reference's
    range, the paper's normalisation); nan for a zero span."""
    span = float(np.ptp(reference)) if span is None else float(span)
    if not span:
        return float("nan")
    return float(100.0 * np.sqrt(np.mean((np.asarray(reference) - output) ** 2)) / span)


def mate(reference: np.ndarray, output: np.ndarray) -> float:
    """Maximum absolute tracking error."""
    return float(np.max(np.abs(np.asarray(reference) - output)))


def at_ticks(t_ctl: np.ndarray, r: np.ndarray, t_tr: np.ndarray,
             y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tick times, reference, output) at the controller ticks: each tick takes the trace
    row recorded at its time (a trace shorter than the ticks drops the late ones)."""
    n = min(len(t_ctl), len(r))
    t = np.asarray(t_ctl[:n])
    idx = np.searchsorted(t_tr, t - 1e-9)
    ok = idx < len(y)
    return t[ok], np.asarray(r[:n])[ok], np.asarray(y)[idx[ok]]


def summarise(f, roles: dict[str, str], limits: dict, references: dict[str, str],
              wall_time_s: float, beats: dict[str, np.ndarray] | None = None) -> dict:
    """The summary.json blocks that every run has, from an open run file; channels are
    found through the roles (role -> channel) and the controller's references
    (role -> log channel of its reference), never by name. `beats`: the run's
    `beat_table`, when the caller has it already."""
    traces = f["traces"]
    n = min(traces[c].shape[0] for c in traces)  # a live file: channels a block apart
    time = traces["time"][:n]
    sim = float(time[-1]) if time.size else 0.0
    out = {"sim_time_s": sim, "real_time_factor": sim / wall_time_s if wall_time_s > 0 else None}
    ctl = f["controller"]
    out["controller_timing_us"] = percentiles_us(ctl["time_us"][:] if "time_us" in ctl else np.empty(0))
    violations = {"position": None, "velocity": None, "current": None}
    for key, lim in limits.items():
        # None: not part of this plant (or not recorded)
        violations[key] = (count_outside(traces[lim.channel][:n], lim.min, lim.max)
                           if lim.channel in traces else None)
    out["constraint_violations"] = violations
    icp = {}
    icp_ch = roles.get("icp")
    if icp_ch is not None and icp_ch in traces and n > 0:
        p = traces[icp_ch][:n]
        icp = {"channel": icp_ch, "mean_mmHg": float(p.mean()), "min_mmHg": float(p.min()),
               "max_mmHg": float(p.max())}
        table = beats if beats is not None else beat_table(f, roles)
        if table is not None:
            if table["p2p"].size:
                icp["beats"] = int(table["p2p"].size)
                icp["beat_mean_mmHg"] = float(table["mean"].mean())
                icp["beat_p2p_mmHg"] = float(table["p2p"].mean())
                # the clinical fields amp_mmHg, p2_p1, rap, from the same per-beat table
                icp.update(waveform_fields(time, p, table["start_s"], table["amp"], table["p2_p1"]))
    out["icp"] = icp
    out["tracking"] = tracking_block(f, roles, references)
    out["learning"] = {}
    return out


def tracking_block(f, roles: dict[str, str], references: dict[str, str]) -> dict:
    """NRMSE and MATE of a role's channel (position first) against the controller's
    reference for it, at the controller ticks over the whole run (the paper's
    definitions, true position)."""
    ctl, tr = f["controller"], f["traces"]
    order = sorted(references, key=lambda r: r != "position")
    role = next((r for r in order if references[r] in ctl and roles.get(r, "") in tr), None)
    if role is None or "time" not in ctl:
        return {}
    act = roles[role]
    _, r, y = at_ticks(ctl["time"][:], ctl[references[role]][:], tr["time"][:], tr[act][:])
    if r.size < 2:
        return {}
    return {"nrmse_pct": nrmse_pct(r, y), "mate_mm": mate(r, y), "samples": int(r.size),
            "channel": act}


def beat_table(f, roles: dict[str, str]) -> dict[str, np.ndarray] | None:
    """Per-beat ICP table of a run file, from its recorded ECG and ICP roles."""
    traces = f["traces"]
    icp_ch, ecg_ch = roles.get("icp"), roles.get("ecg")
    if icp_ch is None or ecg_ch is None or icp_ch not in traces or ecg_ch not in traces:
        return None
    n = min(traces[c].shape[0] for c in ("time", icp_ch, ecg_ch))
    time = traces["time"][:n]
    return per_beat(time, traces[icp_ch][:n], r_peaks(time, traces[ecg_ch][:n]))
