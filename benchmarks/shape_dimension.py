"""The 2-D against the 6-D pulse on the AMP-doubling task: a table.

    python benchmarks/shape_dimension.py [--seeds 1 2 3] [--iterations 40] [--out DIR]

Both runs are scenarios/modulation_90bpm.yaml (the paper's phantom at 90 BPM, offset-free
MPC) with the cost's amplitude term on the first-harmonic amplitude AMP (target 2x the
baseline's) instead of peak-to-peak, and the same iteration budget. The 2-D pulse learns
delay and magnitude (the paper's), the 6-D pulse also rise, up, fall and the negative
magnitude, within bounds that keep the pulse inside the 0.667 s beat and the tracking
stable (ramps of 0.02 s or dips of 0.2-0.3 mm made the motor and balloon diverge in some
beats: docs/morphology.md). GP-UCB takes its
settings by dimension (icpwb.learning.bo.dimension_settings). Printed per seed and as the
median over seeds: the final run's AMP and peak-to-peak amplification, its mean rise
against the baseline and against the rest before it, J_best and the iteration it came at,
and the constraint violations counted over the whole run (samples).
"""
from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "modulation_90bpm.yaml"
SIX_D = {"learn": ["delay_s", "magnitude_mm", "rise_s", "up_s", "fall_s", "neg_magnitude_mm"],
         "rise_s": [0.04, 0.12], "up_s": [0.0, 0.1], "fall_s": [0.04, 0.12],
         "neg_magnitude_mm": [0.0, 0.1]}
COLUMNS = ("AMP x", "p2p x", "mean rise %", "vs rest %", "J_best", "best at", "violations")


def scenario(dims: int, seed: int, iterations: int) -> dict:
    """modulation_90bpm with the AMP target, the given pulse and budget."""
    data = yaml.safe_load(SCENARIO.read_text())
    data = copy.deepcopy(data)
    data["name"] = f"amp_doubling_{dims}d_seed{seed}"
    data["seed"] = seed
    data["duration"] = 60.0 * iterations
    learning = data["learning"]
    learning |= {"iterations": iterations, "targets": [{"metric": "amp", "value": 2.0}]}
    learning.pop("random_points", None)  # by dimension (bo.dimension_settings)
    learning.pop("beta", None)
    if dims == 6:
        learning |= SIX_D
    return data


def run(dims: int, seed: int, iterations: int, out: Path) -> tuple[float, ...]:
    sys.path.insert(0, str(ROOT))
    from icpwb.cosim.config.scenario import parse_scenario
    from icpwb.cosim.run.runner import run_scenario

    data = scenario(dims, seed, iterations)
    summary = run_scenario(parse_scenario(data, data["name"], SCENARIO.parent), out)
    icp, learning = summary["icp"], summary["learning"]
    cv = summary["constraint_violations"]
    return (icp["amplification_amp"], icp["amplification"], icp["max_mean_increase_pct"],
            icp["max_mean_increase_vs_rest_pct"], learning["J_best"], learning["best_iteration"],
            sum(v or 0 for v in cv.values()))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--out", type=Path, default=None, help="run folder (default: a temporary one)")
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="shape_dimension_"))
    rows: dict[int, list[tuple[float, ...]]] = {2: [], 6: []}
    print(f"| pulse | seed | {' | '.join(COLUMNS)} |")
    print("|---|---|" + "---|" * len(COLUMNS))
    for seed in args.seeds:
        for dims in (2, 6):
            r = run(dims, seed, args.iterations, out)
            rows[dims].append(r)
            print(f"| {dims}-D | {seed} | " + " | ".join(
                f"{v:.3f}" if i < 5 else f"{v:.0f}" for i, v in enumerate(r)) + " |", flush=True)
    for dims, rs in rows.items():
        med = [statistics.median(col) for col in zip(*rs)]
        print(f"| {dims}-D | median | " + " | ".join(
            f"{v:.3f}" if i < 5 else f"{v:.0f}" for i, v in enumerate(med)) + " |")
    print(f"runs in {out}")


if __name__ == "__main__":
    main()
