"""Does the balloon pulse move P2/P1 on the nph phantom, and which way? Hand-picked pulses.

    python benchmarks/pulse_morphology.py [--duration 20]

scenarios/morphology_nph.yaml without learning and without sensor noise (the plant, the
offset-free MPC tracking a fixed pulse every beat, 60 BPM), once per pulse below. Printed
per pulse, over the beats after 10 s: the mean ICP's rise against the run at rest (the
motor holding its baseline), AMP in multiples of the rest's, and the median P2/P1 of the
ICP sampled as the controller samples it (100 Hz) and of the 1 kHz trace
(icpwb.cosim.results.waveform), with the spread (std over beats) of the 100 Hz one, and
the balloon volume's range. A pulse whose run fails prints the failure.
"""
from __future__ import annotations

import argparse
import copy
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "morphology_nph.yaml"
PULSES = [dict(magnitude_mm=0.0)] + [
    dict(delay_s=d, magnitude_mm=m, neg_magnitude_mm=n)
    for d in (0.0, 0.1, 0.15, 0.2, 0.25) for m, n in ((0.3, 0.0), (0.6, 0.0), (0.3, 0.3))]


def measure(pulse: dict, duration: float, out: Path) -> dict[str, float]:
    sys.path.insert(0, str(ROOT))
    import h5py

    from icpwb.cosim.config.scenario import parse_scenario
    from icpwb.cosim.results import waveform as wf
    from icpwb.cosim.run.runner import run_scenario
    from icpwb.errors import RunFailed

    data = copy.deepcopy(yaml.safe_load(SCENARIO.read_text()))
    data.pop("learning")
    data["plant"].pop("noise")
    data |= {"name": "pulse", "duration": duration}
    data["reference"] |= pulse
    try:
        run_scenario(parse_scenario(data, "pulse", SCENARIO.parent), out)
    except RunFailed as exc:  # a pulse the phantom does not survive is a result too
        return {"failed": str(exc).split(": ", 2)[-1][:110]}
    with h5py.File(out / "pulse" / "run.h5", "r") as f:
        t, p = f["traces/time"][:], f["traces/Phantom.icp"][:]
        beats = f["beats/start_s"][:]
        vol = f["traces/Balloon.volume"][:]
    beats = beats[beats > 10.0]
    r100 = wf.beat_p2_p1(t[::10], p[::10], beats)
    inside = (t >= beats[0]) & (t < beats[-1])
    return {"mean": float(p[inside].mean()), "amp": float(np.nanmean(wf.beat_amplitudes(t, p, beats))),
            "p2_p1_100": float(np.nanmedian(r100)), "sd_100": float(np.nanstd(r100)),
            "p2_p1_1k": float(np.nanmedian(wf.beat_p2_p1(t, p, beats))),
            "vol_min": float(vol[inside].min()), "vol_max": float(vol[inside].max())}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="pulse_morphology_"))
    rest = None
    print("| delay s | magnitude mm | neg. magnitude mm | mean rise % | AMP x | P2/P1 (100 Hz) | "
          "std | P2/P1 (1 kHz) | balloon ml |")
    print("|---|---|---|---|---|---|---|---|---|")
    for pulse in PULSES:
        m = measure(pulse, args.duration, out)
        if "failed" in m:
            print(f"| {pulse.get('delay_s', '-')} | {pulse['magnitude_mm']} | "
                  f"{pulse.get('neg_magnitude_mm', '-')} | failed: {m['failed']} |||||", flush=True)
            continue
        rest = rest or m
        print(f"| {pulse.get('delay_s', '-')} | {pulse['magnitude_mm']} | "
              f"{pulse.get('neg_magnitude_mm', '-')} | {100 * (m['mean'] / rest['mean'] - 1):+.2f} | "
              f"{m['amp'] / rest['amp']:.2f} | {m['p2_p1_100']:.3f} | {m['sd_100']:.3f} | "
              f"{m['p2_p1_1k']:.3f} | {m['vol_min']:.2f}-{m['vol_max']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
