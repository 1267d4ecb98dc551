"""scripts/lambda_tradeoff.py: the trade-off table and figure from a lambda batch's batch.csv."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "lambda_tradeoff.py"
HEADER = ["learning.cost_lambda", "seed", "label", "status", "stop_reason", "icp_mean_mmHg",
          "icp_p2p_mmHg", "amplification", "max_mean_increase_pct", "nrmse_pct", "violations",
          "realtime_factor", "run_file"]


def _batch(folder: Path, rows: list[tuple]) -> None:
    with open(folder / "batch.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(HEADER)
        for lam, seed, status, a, r in rows:
            w.writerow([lam, seed, f"x-{lam}-{seed}", status, "", 15.0, 1.0, a, r, 1.0, 0, 10.0, ""])


def _run(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def test_table_medians_scores_and_slope_by_hand(tmp_path):
    _batch(tmp_path, [(0.0, 1, "complete", 2.0, 0.8), (0.0, 2, "complete", 1.9, 0.6),
                      (0.0, 3, "complete", 2.1, 0.9),
                      (1.0, 1, "complete", 1.5, 0.4), (1.0, 2, "failed", "", ""),
                      (1.0, 3, "complete", 1.7, 0.6)])
    proc = _run(tmp_path, "--out", tmp_path / "fig")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    # lambda 0: A 1.9 / 2.0 / 2.1, r 0.6 / 0.8 / 0.9, scores 0 - (0.01, 0, 0.01): median -0.01
    assert "| 0 | 3 | 1.900 / 2.000 / 2.100 | 0.60 / 0.80 / 0.90 | -0.010 |" in out
    # lambda 1, the failed run left out: scores -(0.25 + 0.16) = -0.41, -(0.09 + 0.36) = -0.45
    assert "| 1 | 2 | 1.500 / 1.600 / 1.700 | 0.40 / 0.50 / 0.60 | -0.430 |" in out
    # k = median of r / (A - 1) at lambda 0: 0.8 / 1.0, 0.6 / 0.9, 0.9 / 1.1 -> 0.8
    assert "k = median r / (A - 1) at lambda = 0: 0.800" in out
    png = tmp_path / "fig" / "lambda_tradeoff.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def test_the_proportional_optimum_by_hand():
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        from lambda_tradeoff import proportional_optimum
    finally:
        sys.path.pop(0)
    import numpy as np
    a, r = proportional_optimum(np.array([0.0, 1.0, 4.0]), 0.5)
    # lambda k^2 = 0, 0.25, 1: A* = 2, 2.25 / 1.25 = 1.8, 3 / 2 = 1.5; r* = k (A* - 1)
    assert a == pytest.approx([2.0, 1.8, 1.5], rel=1e-14)
    assert r == pytest.approx([0.5, 0.4, 0.25], rel=1e-14)


@pytest.mark.parametrize("content, message", [
    (None, "no batch.csv"),
    ("seed,status,amplification,max_mean_increase_pct\n1,complete,2.0,0.5\n", "not a lambda sweep"),
    (",".join(HEADER) + "\n", "no complete learning run"),
])
def test_bad_batches_are_refused_with_a_reason(tmp_path, content, message):
    if content is not None:
        (tmp_path / "batch.csv").write_text(content)
    proc = _run(tmp_path)
    assert proc.returncode != 0 and message in proc.stderr
