"""The learning report (learning curve, Fig. 4-6, Table III) and the /learning layout
(icpwb.learning.io) on a synthetic run file written through a ResultSink: no FMUs and no simulation needed."""
from __future__ import annotations

import csv
import json
from dataclasses import fields
from pathlib import Path

import h5py
import numpy as np
import pytest

from icpwb.cosim.results.figures import pyplot
from icpwb.learning.io import (GRIDS, Info, IterationRow, LearningWriter, PeriodRow, Posterior,
                         PosteriorRow, columns, has_learning, read_info, read_posterior,
                         read_table)
from icpwb.learning.report import _signal_figure, _snapshots, learning_figures
from wbtest_learning import H5Sink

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


def _learning_loop(rng: np.random.Generator):
    """Thetas of every iteration (random first, then the acquisition's argmax), the grids,
    and the posterior snapshots after each fit."""
    grid_d, grid_m = np.linspace(*DELAY_BOUNDS, 20), np.linspace(*MAG_BOUNDS, 15)
    d, m = np.meshgrid(grid_d, grid_m)  # (G2, G1)
    theta = np.column_stack([rng.uniform(*DELAY_BOUNDS, N_RANDOM), rng.uniform(*MAG_BOUNDS, N_RANDOM)])
    snaps = []
    for n in range(N_RANDOM, N_ITER + 1):
        mean, std = _posterior(theta, _score(*theta.T), d, m)
        acq = mean + BETA * std
        i = np.unravel_index(np.argmax(acq), acq.shape)
        nxt = (grid_d[i[1]], grid_m[i[0]])
        snaps.append((PosteriorRow(n, *nxt), Posterior(mean, std, acq)))
        if n < N_ITER:
            theta = np.vstack([theta, nxt])
    return theta, (grid_d, grid_m), snaps


ROLES = {"icp": "Brain.icp", "position": "Drive.position"}  # not the built-in names
REFERENCES = {"position": "setpoint_mm"}


def _write_run(path: Path, learning: bool = True) -> dict:
    """A run file with traces, the controller's reference and (optionally) a full
    /learning group written through LearningWriter; returns what was written."""
    rng = np.random.default_rng(3)
    theta, grids, snaps = _learning_loop(rng)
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
    info = Info(baseline_mean_mmHg=BASE_MEAN, baseline_p2p_mmHg=BASE_AMP, p2p_ref_mmHg=BASE_AMP,
                cost_lambda=0.5, beta=BETA, n_random=float(N_RANDOM),
                theta_best_delay_s=theta[best, 0], theta_best_magnitude_mm=theta[best, 1],
                J_best=float(_score(*theta[best])), baseline_start_s=BASELINE[0],
                baseline_end_s=BASELINE[1], final_start_s=FINAL[0], final_end_s=FINAL[1],
                actuated_mean_mmHg=BASE_MEAN * (1 + 0.1 * (gain[best] - 1)),
                actuated_p2p_mmHg=final_amp, amplification=final_amp / BASE_AMP,
                max_mean_increase_pct=10.0 * (gain.max() - 1))
    n_per = int(ITER_LEN / PERIOD)
    J = _score(*theta.T)
    iterations = [IterationRow(k + 1, *theta[k], starts[k], J[k], 1, n_per - 1, 1, ends[k],
                               BASE_AMP * gain[k], BASE_MEAN * (1 + 0.1 * (gain[k] - 1)),
                               BASE_MEAN - 0.01 * k)
                  for k in range(N_ITER)]
    periods = [PeriodRow(LEARN_START + PERIOD * q, LEARN_START + PERIOD * (q + 1), q // n_per + 1,
                         int(q % n_per > 0), 0.05 * np.exp(-(q % n_per)),
                         iterations[q // n_per].mean_mmHg, iterations[q // n_per].p2p_mmHg,
                         J[q // n_per]) for q in range(N_ITER * n_per)]

    with h5py.File(path, "w") as f:
        f.attrs["roles"] = json.dumps(ROLES)
        f.attrs["references"] = json.dumps(REFERENCES)
        f["traces/time"] = t
        f["traces/" + ROLES["icp"]] = icp
        f["traces/" + ROLES["position"]] = reference(t - 0.01) + 0.002 * rng.standard_normal(t.size)
        f["controller/time"] = tc
        f["controller/" + REFERENCES["position"]] = reference(tc)
        f.create_group("learning")
        if learning:
            out = LearningWriter(H5Sink(f), {"energy": "mean", "delay_bounds": np.array(DELAY_BOUNDS)},
                                 *grids)
            out.info(**vars(info))
            for row in iterations:
                out.iteration(row)
            for row in periods:
                out.period(row)
            for row, post in snaps:
                out.posterior(row, post)
    return {"info": info, "iterations": iterations, "periods": periods, "snaps": snaps,
            "grids": grids}


MAGIC = {".png": b"\x89PNG", ".pdf": b"%PDF"}


def test_learning_figures_write_every_figure_and_table_iii(tmp_path):
    attrs = vars(_write_run(tmp_path / "run.h5")["info"])
    out = tmp_path / "report"
    with h5py.File(tmp_path / "run.h5", "r") as f:
        made = learning_figures(f, out)
    stems = {"learning_curve", "fig4_bo_posterior", "fig5_bo_iterations", "fig6_final_modulation"}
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
    assert rows.pop("quantity") == ("unit", "value") and len(rows) == 18
    assert float(rows["amplification factor"][1]) == pytest.approx(attrs["amplification"])
    assert rows["iterations"] == ("-", str(N_ITER))
    assert rows["iterations that hit the settling cap"] == ("-", "0")  # all settled
    assert float(rows["learning time (simulated, first theta to last score)"][1]) == \
        pytest.approx(N_ITER * ITER_LEN)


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


def test_io_round_trip_through_a_sink(tmp_path):
    """What LearningWriter appends, the readers give back: every column, unit and scalar."""
    written = _write_run(tmp_path / "run.h5")
    with h5py.File(tmp_path / "run.h5", "r") as f:
        assert has_learning(f)
        for table, rows in ((IterationRow, written["iterations"]), (PeriodRow, written["periods"])):
            back = read_table(f, table)
            for name, unit in columns(table):
                assert np.array_equal(getattr(back, name), [getattr(r, name) for r in rows],
                                      equal_nan=True), name
                assert f[table.PATH][name].attrs["unit"] == unit
        assert f[IterationRow.PATH].attrs["energy"] == "mean"
        np.testing.assert_equal(vars(read_info(f)), vars(written["info"]))  # NaN == NaN
        grid_d, grid_m, rows, post = read_posterior(f)
        assert np.array_equal(grid_d, written["grids"][0]) and np.array_equal(grid_m, written["grids"][1])
        assert np.array_equal(rows.after_iteration, [r.after_iteration for r, _ in written["snaps"]])
        for fld in fields(Posterior):
            assert np.array_equal(getattr(post, fld.name),
                                  [getattr(p, fld.name) for _, p in written["snaps"]])
        assert set(f[PosteriorRow.PATH].attrs) == set(GRIDS)


def test_readers_cut_a_killed_file_to_complete_rows(tmp_path):
    """A file whose last row reached only some columns (killed between two writes) reads
    as the rows complete in all of them; a missing table reads as None."""
    _write_run(tmp_path / "run.h5")
    with h5py.File(tmp_path / "run.h5", "r+") as f:
        first = f[IterationRow.PATH][columns(IterationRow)[0][0]]
        first.resize((len(first) + 1,))  # a row begun but not finished
        mean = f[PosteriorRow.PATH + "/mean"]
        mean.resize((len(mean) + 1, *mean.shape[1:]))  # a surface ahead of its row
        del f[PeriodRow.PATH]
    with h5py.File(tmp_path / "run.h5", "r") as f:
        assert len(read_table(f, IterationRow).J) == N_ITER
        assert len(read_posterior(f)[3].mean) == N_ITER - N_RANDOM + 1
        assert read_table(f, PeriodRow) is None
        assert learning_figures(f, tmp_path / "report")  # Fig. 5 without shading, the rest


def test_signal_figures_find_their_channels_through_the_roles(tmp_path):
    _write_run(tmp_path / "run.h5")
    plt = pyplot()
    with h5py.File(tmp_path / "run.h5", "r") as f:
        fig, ax_icp, ax_pos = _signal_figure(f, 10.0, 20.0, figsize=(4, 3))
        assert len(ax_icp.lines) == 1 and len(ax_pos.lines) == 2  # ICP; reference, position
        assert ax_icp.lines[0].get_xdata().min() >= 10.0
        plt.close(fig)
    with h5py.File(tmp_path / "run.h5", "r+") as f:
        del f.attrs["roles"]  # an old or foreign file: nothing is guessed from names
    with h5py.File(tmp_path / "run.h5", "r") as f:
        fig, ax_icp, ax_pos = _signal_figure(f, 10.0, 20.0, figsize=(4, 3))
        assert len(ax_icp.lines) == 0 and len(ax_pos.lines) == 1
        plt.close(fig)


def _texts(fig) -> list[str]:
    return [t.get_text() for t in fig.axes[0].texts]


def test_final_modulation_quotes_the_rest_it_shows(tmp_path):
    """The grey box is the rest measured just before the final run, over its own beats
    (59-64 s), never the initial baseline (2-8 s) over a window holding learning pulses;
    a file without a measured rest names the initial baseline's span and draws no line."""
    from icpwb.learning.report import draw_final_modulation
    _write_run(tmp_path / "run.h5")
    with h5py.File(tmp_path / "run.h5", "r") as f:
        fig = draw_final_modulation(f, before=8.0)  # from 56 s: the last iteration's end
    texts = _texts(fig)
    assert not any("rest" in t for t in texts)
    assert any(t.startswith("initial baseline (2-8 s)\nmean 10.00 mmHg") for t in texts)
    assert len(fig.axes[0].collections) == 1  # the actuated mean's line; none for the baseline
    pyplot().close(fig)
    with h5py.File(tmp_path / "run.h5", "r+") as f:
        for name, value in (("rest_start_s", 59.0), ("rest_mean_mmHg", 9.96),
                            ("rest_p2p_mmHg", 4.02), ("rest_amp_mmHg", 1.99)):
            f["learning/info"][name][0] = value
        fig = draw_final_modulation(f, before=8.0)
    texts = _texts(fig)
    assert "rest before\nmean 9.96 mmHg\npeak-to-peak 4.02 mmHg\nAMP 1.99 mmHg" in texts
    spans = [(p.get_x(), p.get_x() + p.get_width()) if hasattr(p, "get_width")
             else tuple(np.asarray(p.get_xy())[:, 0][[0, 2]]) for p in fig.axes[0].patches]
    assert any(np.allclose(s, (59.0, FINAL[0])) for s in spans)
    lines = [seg for c in fig.axes[0].collections for seg in c.get_segments()]
    rest_line = [seg for seg in lines if np.isclose(seg[0][1], 9.96)]
    assert rest_line and np.allclose([rest_line[0][0][0], rest_line[0][1][0]], [59.0, FINAL[0]])
    pyplot().close(fig)
