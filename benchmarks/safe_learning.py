"""Safe GP-UCB against the paper's GP-UCB at 90 BPM: what each evaluates, and what it finds.

    python benchmarks/safe_learning.py [--seeds 1 2] [--out DIR]

Runs scenarios/modulation_90bpm.yaml (gp_ucb) and scenarios/safe_modulation_90bpm.yaml
(safe_ucb) at each seed and prints, per run: iterations; the largest mean-ICP rise of an
evaluated point (its counted beats' mean against the rest just before it, in %), and of any
single beat while learning; how many points rose above 1 %; the first iteration whose
amplification lies within 2.0 +- 0.1 and the best-J iteration; the final run's
amplification and mean rise. `safe_ucb` comes from the package's entry points.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def figures(run_dir: Path, limit_pct: float = 1.0) -> dict:
    """The comparison's numbers from one run's summary.json and run.h5."""
    from icpwb.learning.io import IterationRow, PeriodRow, read_info, read_table

    summary = json.loads((run_dir / "summary.json").read_text())
    with h5py.File(run_dir / "run.h5", "r") as f:
        it, per, info = read_table(f, IterationRow), read_table(f, PeriodRow), read_info(f)
    a0 = info.baseline_p2p_mmHg
    # against the rest just before each point (what the safe learner is told), not the drifted start
    rest = it.rest_mean_mmHg
    rise = 100.0 * (it.mean_mmHg - rest) / rest
    beat_rest = rest[per.iteration.astype(int) - 1]
    beat_rise = 100.0 * (per.mean_mmHg - beat_rest) / beat_rest
    amp = it.p2p_mmHg / a0
    within = np.flatnonzero(np.abs(amp - 2.0) <= 0.1)
    icp, learning = summary["icp"], summary["learning"]
    return {"status": summary["status"], "iterations": learning["iterations"],
            "max_rise_point_pct": float(rise.max()),
            "points_above_limit": int(np.sum(rise > limit_pct)),
            "max_rise_counted_beat_pct": float(beat_rise[per.counted > 0].max()),
            "max_rise_any_beat_pct": float(beat_rise.max()),
            "first_within_2pm0.1": int(it.iteration[within[0]]) if within.size else None,
            "best_iteration": learning.get("best_iteration"),
            "theta_best": learning.get("theta_best"),
            "final_amplification": icp.get("amplification"),
            "final_max_mean_increase_pct": icp.get("max_mean_increase_pct"),
            "final_max_mean_increase_vs_rest_pct": icp.get("max_mean_increase_vs_rest_pct"),
            "sim_s": summary["sim_time_s"], "wall_s": summary["wall_time_s"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    from icpwb.cosim.run.runner import run_scenario, with_seed
    from icpwb.cosim.config.scenario import load_scenario

    out = args.out or Path(tempfile.mkdtemp(prefix="safe_learning_"))
    rows = []
    for seed in args.seeds:
        for name in ("modulation_90bpm", "safe_modulation_90bpm"):
            loaded = with_seed(load_scenario(ROOT / "scenarios" / f"{name}.yaml"), seed)
            run_scenario(loaded, out / f"seed{seed}")
            rows.append((seed, name, figures(out / f"seed{seed}" / loaded.scenario.name)))
    for seed, name, r in rows:
        print(f"seed {seed} {name}: " + json.dumps(r))
    print(f"runs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
