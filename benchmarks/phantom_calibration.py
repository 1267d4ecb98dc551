"""Calibration of the physiological phantom (PhantomPhysio) for its two presets.

For each preset (scenarios/phantom_healthy.yaml, phantom_nph.yaml) and heart rate: the
start offset V_start of the CSF volume that puts the mean ICP at Pss + I_f*R_out from the
start (secant on the mean over the beats in 12-22 s, after the windkessel's start
transient; the phantom alone through fmpy); the shipped plant-only scenario at that rate
and V_start, its summary's mean ICP, AMP and P2/P1, and the drift of the mean (last 10 s
against 15-25 s); then a
bolus test (the balloon volume stepped 0, 0.5, 1.0, 1.5, 2.0 ml every 12 s, the phantom
alone): the pressure-volume index from the first step, PVI = 0.5 ml * ln(10)/ln(P1/P0),
and Avezaat's line AMP = slope*(mean - P_0) fitted over the steps.

    .venv/bin/python benchmarks/phantom_calibration.py [--duration 60] [--rates 60 90 120]
"""
from __future__ import annotations

import argparse
import copy
import math
import tempfile
from pathlib import Path

import fmpy
import h5py
import numpy as np

from icpwb.cosim.config.plant import builtin_fmu
from icpwb.cosim.config.scenario import SCENARIO_DIR, load_scenario, parse_scenario
from icpwb.cosim.results import waveform as wf
from icpwb.cosim.results.beats import r_peaks
from icpwb.cosim.run.runner import run_scenario

PRESETS = ("healthy", "nph")
STEPS_ML = (0.0, 0.5, 1.0, 1.5, 2.0)
STEP_S = 12.0


def preset_raw(preset: str) -> dict:
    return copy.deepcopy(load_scenario(SCENARIO_DIR / f"phantom_{preset}.yaml").raw)


def run(raw: dict, out: Path) -> tuple[dict, Path]:
    summary = run_scenario(parse_scenario(raw, raw["name"], SCENARIO_DIR), out)
    return summary, Path(summary["run_file"])


def mean_icp(params: dict, hr: float, v_start: float) -> float:
    """Mean ICP over the whole beats in 12-22 s of the phantom alone."""
    r = fmpy.simulate_fmu(str(builtin_fmu("PhantomPhysio")), stop_time=22.0, output_interval=1e-3,
                          start_values=dict(params, heart_rate=hr, V_start=v_start),
                          output=["icp", "ecg"])
    t, p, ecg = (np.array(r[k], float) for k in ("time", "icp", "ecg"))
    b = r_peaks(t, ecg)
    b = b[b >= 12.0]
    m = (t >= b[0]) & (t < b[-1])
    return float(p[m].mean())


def v_start(params: dict, hr: float) -> float:
    """V_start [ml] with mean ICP = Pss + I_f*R_out (model defaults Pss 6, I_f 0.35 ml/min)."""
    p_rest = params.get("Pss", 6.0) + params.get("I_f", 0.0058333) * params["R_out"]
    params = {k: v for k, v in params.items() if k not in ("heart_rate", "V_start")}
    v0, f0 = 0.0, math.log(mean_icp(params, hr, 0.0) / p_rest)
    v1 = -f0 / params["E"]
    for _ in range(3):
        f1 = math.log(mean_icp(params, hr, v1) / p_rest)
        if abs(f1) < 1e-6 or f1 == f0:
            break
        v0, f0, v1 = v1, f1, v1 - f1 * (v1 - v0) / (f1 - f0)
    return v1


def drift_pct(path: Path) -> float:
    with h5py.File(path) as f:
        t, p = f["traces/time"][:], f["traces/Phantom.icp"][:]
    first, last = p[(t >= 15.0) & (t < 25.0)].mean(), p[t >= t[-1] - 10.0].mean()
    return float(100.0 * (last - first) / first)


def bolus(preset: str, hr: float, out: Path) -> tuple[float, float, float]:
    """(PVI [ml], Avezaat slope [1], Avezaat intercept P_0 [mmHg]) from balloon-volume steps."""
    raw = preset_raw(preset)
    phantom = raw["plant"]["fmus"]["Phantom"]
    phantom["parameters"]["heart_rate"] = hr
    phantom["parameters"]["V_start"] = v_start(phantom["parameters"], hr)
    raw["plant"]["fmus"] = {"Phantom": phantom}
    raw["plant"]["connections"] = []
    raw["plant"]["inputs"] = {"Phantom.balloon_volume": {"steps": {
        "points": [[k * STEP_S, v] for k, v in enumerate(STEPS_ML)]}}}
    raw["roles"] = {"icp": "Phantom.icp", "ecg": "Phantom.ecg"}
    raw["duration"] = STEP_S * len(STEPS_ML)
    raw["name"] = f"bolus_{preset}_{int(hr)}"
    _, path = run(raw, out)
    with h5py.File(path) as f:
        t, p, ecg = f["traces/time"][:], f["traces/Phantom.icp"][:], f["traces/Phantom.ecg"][:]
    b = r_peaks(t, ecg)
    means, amps = [], []
    for k in range(len(STEPS_ML)):
        # the last 7 s of each step: the fast vascular and cranio-spinal transients are over
        bk = b[(b >= k * STEP_S + 5.0) & (b <= (k + 1) * STEP_S)]
        m = (t >= bk[0]) & (t < bk[-1])
        means.append(float(p[m].mean()))
        amps.append(float(np.mean(wf.beat_amplitudes(t, p, bk))))
    pvi = (STEPS_ML[1] - STEPS_ML[0]) * math.log(10.0) / math.log(means[1] / means[0])
    slope, intercept = np.polyfit(means, amps, 1)
    return pvi, float(slope), float(-intercept / slope)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[60.0, 90.0, 120.0])
    args = ap.parse_args()
    print(f"{'preset':8} {'HR':>4} {'mean':>6} {'AMP':>6} {'P2/P1':>6} {'p2p':>6} "
          f"{'PVI':>6} {'ln10/E':>6} {'R_out':>7} {'AMP/(P-P0)':>10} {'P0':>6} "
          f"{'V_start':>8} {'drift%':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for preset in PRESETS:
            for hr in args.rates:
                raw = preset_raw(preset)
                params = raw["plant"]["fmus"]["Phantom"]["parameters"]
                params["heart_rate"] = hr
                params["V_start"] = v0 = v_start(params, hr)
                raw["duration"] = args.duration
                raw["name"] = f"phantom_{preset}_{int(hr)}"
                summary, path = run(raw, out)
                icp = summary["icp"]
                pvi, slope, p0 = bolus(preset, hr, out)
                print(f"{preset:8} {hr:4.0f} {icp['mean_mmHg']:6.2f} {icp['amp_mmHg']:6.3f} "
                      f"{icp['p2_p1']:6.3f} {icp['beat_p2p_mmHg']:6.3f} {pvi:6.1f} "
                      f"{math.log(10.0) / params['E']:6.1f} {params['R_out'] / 60.0:7.2f} "
                      f"{slope:10.3f} {p0:6.2f} {v0:8.4f} {drift_pct(path):7.3f}", flush=True)


if __name__ == "__main__":
    main()
