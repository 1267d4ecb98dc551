"""The learning report (Fig. 5-7, Table III) on a synthetic run file with the layout the
learning layer writes: no FMUs and no simulation needed."""
from __future__ import annotations

import csv
from pathlib import Path

import h5py
import numpy as np
import pytest

from learning.report import _snapshots, learning_figures

PERIOD = 1.0  # s, 60 BPM
BASELINE = (2.0, 8.0)
LEARN_START, ITER_LEN, N_ITER, N_RANDOM = 10.0, 4.0, 12, 3
FINAL = (64.0, 74.0)  # after 6 s at rest
DELAY_BOUNDS, MAG_BOUNDS = (0.0, 0.5), (0.1, 1.0)
BETA, BASE_MEAN, BASE_AMP = 2.0, 10.0, 4.0


def _score(delay: np.ndarray | float, magnitude: np.ndarray | float) -> np.ndarray:
    """The synthetic objective J(theta), largest at (0.22 s, 0.75 mm)."""
    return np.exp(-((delay - 0.22) / 0.12) ** 2 - ((magnitude - 0.75) / 0.35) ** 2)


def _pulse(phase: np.ndarray, delay: float) -> np.ndarray:
    """A triangular pulse of unit height and 0.16 s width, `delay` after each beat."""
    return np.clip(1.0 - np.abs(phase - delay - 0.08) / 0.08, 0.0, None)


def _posterior(points: np.ndarray, values: np.ndarray, d: np.ndarray, m: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """An analytic stand-in for the GP: kernel-weighted mean, std shrinking near data."""
    span = np.array([np.ptp(DELAY_BOUNDS), np.ptp(MAG_BOUNDS)])
    dist2 = (((d[..., None] - points[:, 0]) / span[0]) ** 2
             + ((m[..., None] - points[:, 1]) / span[1]) ** 2)
    w = np.exp(-dist2 / (2 * 0.15 ** 2))
    return (w @ values) / (w.sum(-1) + 0.2), 1.0 / np.sqrt(1.0 + 3.0 * w.sum(-1))


def _learning_loop(rng: np.random.Generator) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Thetas of every iteration (random first, then the acquisition's argmax) and the
    posterior snapshots after each fit."""
    grid_d, grid_m = np.linspace(*DELAY_BOUNDS, 20), np.linspace(*MAG_BOUNDS, 15)
    d, m = np.meshgrid(grid_d, grid_m)  # (G2, G1)
    theta = np.column_stack([rng.uniform(*DELAY_BOUNDS, N_RANDOM), rng.uniform(*MAG_BOUNDS, N_RANDOM)])
    snaps: dict[str, list] = {k: [] for k in ("mean", "std", "acquisition", "after_iteration",
                                              "next_delay_s", "next_magnitude_mm")}
    for n in range(N_RANDOM, N_ITER + 1):
        mean, std = _posterior(theta, _score(*theta.T), d, m)
        acq = mean + BETA * std
        i = np.unravel_index(np.argmax(acq), acq.shape)
        nxt = (grid_d[i[1]], grid_m[i[0]])
        for key, value in zip(snaps, (mean, std, acq, n, *nxt)):
            snaps[key].append(value)
        if n < N_ITER:
            theta = np.vstack([theta, nxt])
    post = {k: np.asarray(v, dtype=float) for k, v in snaps.items()}
    post.update(grid_delay_s=grid_d, grid_magnitude_mm=grid_m)
    return theta, post


def _write_run(path: Path, learning: bool = True) -> dict[str, float]:
    """A run file with traces, controller reference and (optionally) a full /learning
    group; returns the /learning attributes written."""
    rng = np.random.default_rng(3)
    theta, post = _learning_loop(rng)
    starts = LEARN_START + ITER_LEN * np.arange(N_ITER)
    ends = starts + ITER_LEN
    best = int(np.argmax(_score(*theta.T)))
    gain = 1.0 + 0.8 * _score(*theta.T)  # peak-to-peak amplification per iteration

    def active(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per sample: delay, magnitude and amplification of the reference in force."""
        k = np.searchsorted(starts, t, side="right") - 1
        learning_phase = (k >= 0) & (t < ends[-1])
        final = (t >= FINAL[0]) & (t < FINAL[1])
        idx = np.where(final, best, np.clip(k, 0, N_ITER - 1))
        on = learning_phase | final
        return theta[idx, 0], np.where(on, theta[idx, 1], 0.0), np.where(on, gain[idx], 1.0)

    def reference(t: np.ndarray) -> np.ndarray:
        delay, magnitude, _ = active(t)
        return 0.63 + magnitude * _pulse(t % PERIOD, delay)

    t = np.arange(0.0, FINAL[1], 1e-3)
    _, _, amp_gain = active(t)
    amp = BASE_AMP * amp_gain
    icp = (BASE_MEAN + 0.1 * (amp_gain - 1.0) * BASE_MEAN
           + 0.5 * amp * np.sin(2 * np.pi * t / PERIOD) + 0.05 * rng.standard_normal(t.size))
    tc = np.arange(0.0, FINAL[1], 1e-2)

    final_amp = BASE_AMP * gain[best]
    attrs = dict(baseline_mean_mmHg=BASE_MEAN, baseline_amp_mmHg=BASE_AMP, amp_ref_mmHg=BASE_AMP,
                 cost_lambda=0.5, beta=BETA, n_random=float(N_RANDOM),
                 theta_best_delay_s=theta[best, 0], theta_best_magnitude_mm=theta[best, 1],
                 J_best=float(_score(*theta[best])), baseline_start_s=BASELINE[0],
                 baseline_end_s=BASELINE[1], final_start_s=FINAL[0], final_end_s=FINAL[1],
                 actuated_mean_mmHg=BASE_MEAN * (1 + 0.1 * (gain[best] - 1)),
                 actuated_amp_mmHg=final_amp, amplification=final_amp / BASE_AMP,
                 max_mean_increase_pct=10.0 * (gain.max() - 1))

    with h5py.File(path, "w") as f:
        f["traces/time"] = t
        f["traces/Phantom.icp"] = icp
        f["traces/Motor.position"] = reference(t - 0.01) + 0.002 * rng.standard_normal(t.size)
        f["controller/time"] = tc
        f["controller/reference_mm"] = reference(tc)
        group = f.create_group("learning")
        if not learning:
            return attrs
        group.attrs.update(attrs)
        group.attrs["delay_bounds"] = np.array(DELAY_BOUNDS)
        group.attrs["magnitude_bounds"] = np.array(MAG_BOUNDS)
        n_per = int(ITER_LEN / PERIOD)
        iterations = dict(iteration=np.arange(1, N_ITER + 1), delay_s=theta[:, 0],
                          magnitude_mm=theta[:, 1], J=_score(*theta.T),
                          settle_periods=np.ones(N_ITER), counted_periods=np.full(N_ITER, n_per - 1),
                          settled=np.ones(N_ITER), start_s=starts, end_s=ends,
                          amp_mmHg=BASE_AMP * gain, mean_mmHg=BASE_MEAN * (1 + 0.1 * (gain - 1)))
        p_start = LEARN_START + PERIOD * np.arange(N_ITER * n_per)
        p_iter = np.repeat(np.arange(1, N_ITER + 1), n_per)
        periods = dict(start_s=p_start, end_s=p_start + PERIOD, iteration=p_iter,
                       counted=(np.arange(p_start.size) % n_per > 0).astype(float),
                       convergence_mm=0.05 * np.exp(-(np.arange(p_start.size) % n_per)),
                       mean_mmHg=iterations["mean_mmHg"][p_iter - 1],
                       amp_mmHg=iterations["amp_mmHg"][p_iter - 1], J=iterations["J"][p_iter - 1])
        for table, columns in (("iterations", iterations), ("periods", periods), ("posterior", post)):
            for name, values in columns.items():
                group[f"{table}/{name}"] = np.asarray(values, dtype=float)
    return attrs


MAGIC = {".png": b"\x89PNG", ".pdf": b"%PDF"}


def test_learning_figures_write_every_figure_and_table_iii(tmp_path):
    attrs = _write_run(tmp_path / "run.h5")
    out = tmp_path / "report"
    with h5py.File(tmp_path / "run.h5", "r") as f:
        made = learning_figures(f, out)
    stems = {"bo_posterior", "bo_iterations", "final_modulation"}
    expected = {out / f"{s}{ext}" for s in stems for ext in MAGIC} | {
        out / "learning_table.md", out / "learning_table.csv"}
    assert set(made) == expected and len(made) == len(expected)
    for path in made:
        assert path.stat().st_size > 0, path
        if path.suffix in MAGIC:
            assert path.read_bytes().startswith(MAGIC[path.suffix]), path

    table = (out / "learning_table.md").read_text()
    assert f"| amplification factor | {attrs['amplification']:.2f} |" in table
    assert f"| optimal reference delay [s] | {attrs['theta_best_delay_s']:.3f} |" in table
    assert f"| optimal reference magnitude [mm] | {attrs['theta_best_magnitude_mm']:.3f} |" in table
    assert f"| iterations | {N_ITER} |" in table
    increase = attrs["max_mean_increase_pct"] / 100 * BASE_MEAN
    assert f"| max. absolute mean ICP increase [mmHg] | {increase:.2f} |" in table
    with (out / "learning_table.csv").open(newline="") as stream:
        rows = {q: (unit, value) for q, unit, value in csv.reader(stream)}
    assert rows.pop("quantity") == ("unit", "value") and len(rows) == 10
    assert float(rows["amplification factor"][1]) == pytest.approx(attrs["amplification"])
    assert rows["iterations"] == ("-", str(N_ITER))


def test_learning_figures_skip_a_run_without_learning(tmp_path):
    _write_run(tmp_path / "empty_learning.h5", learning=False)  # /learning, no iterations
    with h5py.File(tmp_path / "no_learning.h5", "w") as f:
        f["traces/time"] = np.zeros(3)
    for name in ("empty_learning.h5", "no_learning.h5"):
        with h5py.File(tmp_path / name, "r") as f:
            assert learning_figures(f, tmp_path / "report") == []
    assert not (tmp_path / "report").exists()


def test_snapshots_are_evenly_spaced_and_keep_first_and_last():
    assert _snapshots(10) == [0, 2, 4, 5, 7, 9]
    assert _snapshots(3) == [0, 1, 2]
    assert _snapshots(1) == [0]
    assert _snapshots(0) == []
