"""The fast paths of icpwb.learning.bo and icpwb.cosim.results.recorder give the results of the slow ones.

`UCBOptimizer` reimplements skopt's GP-UCB step for step; it must ask exactly the points
skopt's Optimizer asks (same seed, same data) and predict the same posterior. The
recorder's low-level appends must write what h5py's slicing wrote.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from icpwb.cosim.results.recorder import Recorder, open_run
from scipy.spatial.distance import pdist, squareform

from icpwb.learning.bo import FastGP, SkoptUCBOptimizer, UCBOptimizer, _rbf, make_gp

BOUNDS = [(0.0, 0.2), (0.2, 1.25)]


def J(x: list[float]) -> float:
    return -((x[0] - 0.07) / 0.05) ** 2 - ((x[1] - 0.9) / 0.3) ** 2 + 0.01 * np.sin(40 * x[0])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_fast_learner_asks_what_skopt_asks(seed):
    fast, ref = UCBOptimizer(BOUNDS, seed=seed), SkoptUCBOptimizer(BOUNDS, seed=seed)
    noise = np.random.default_rng(seed)
    for _ in range(12):
        x = fast.ask({})
        assert x == ref.ask({})
        j = J(x) + float(noise.normal(0.0, 0.05))
        fast.tell(x, {}, j, {})
        ref.tell(x, {}, j, {})
    gx, gy = np.linspace(0.0, 0.2, 7), np.linspace(0.2, 1.25, 5)
    a, b = fast.posterior(gx, gy), ref.posterior(gx, gy)
    for name in ("mean", "std", "acquisition"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12)
    assert fast.state() == ref.state()


def test_fast_gp_matches_make_gp():
    rng = np.random.default_rng(0)
    X, y = rng.random((9, 2)), rng.normal(size=9)
    ref = make_gp(2, 4).fit(X, y)
    fast = FastGP(2, 4).fit(X, y)
    np.testing.assert_allclose(fast.theta, ref.kernel_.theta, rtol=1e-12, atol=1e-12)
    Xq = rng.random((50, 2))
    mu_r, sd_r = ref.predict(Xq, return_std=True)
    mu_f, sd_f = fast.predict(Xq, return_std=True)
    np.testing.assert_allclose(mu_f, mu_r, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sd_f, sd_r, rtol=1e-10, atol=1e-12)


def test_the_fast_learner_rejects_points_outside_the_bounds():
    opt = UCBOptimizer(BOUNDS, seed=0)
    with pytest.raises(ValueError, match="not within the bounds"):
        opt.tell([0.3, 1.0], {}, 0.0, {})


def test_a_learning_run_imports_neither_skopt_nor_sklearn():
    """skopt and scikit-learn cost most of a second to import: the learner needs neither."""
    code = ("import sys\nfrom icpwb.learning.bo import UCBOptimizer\n"
            "o = UCBOptimizer([(0.0, 0.2), (0.2, 1.25)], n_random=2, seed=1)\n"
            "for _ in range(4):\n    x = o.ask(); o.tell(x, {}, -sum(x), {})\n"
            "print(sorted(m for m in ('skopt', 'sklearn') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "[]"


def test_low_level_appends_write_every_row_and_dtype(tmp_path):
    rec = Recorder(tmp_path / "r.h5", {"scenario": "x"})
    s = rec.stream("traces", [("time", "s"), ("a", "m"), ("flag", "", "i4")], block_rows=7)
    table = rec.table("learning/periods", [("x", ""), ("y", "")])
    arr = rec.array("learning/posterior/mean", (2, 3), "")
    rec.start()
    expected = []
    for k in range(23):
        row = s.row()
        row[:] = (k * 0.1, k * k, k % 3)
        expected.append((k * 0.1, k * k, k % 3))
        if s.commit():
            s.write()
    table.extend([[1.0, 2.0], [3.0, 4.0]])
    table.append([5.0, 6.0])
    arr.append(np.arange(6.0).reshape(2, 3))
    arr.append(np.ones((2, 2, 3)))
    rec.close("complete")
    with open_run(tmp_path / "r.h5") as f:
        data = np.array(expected)
        np.testing.assert_array_equal(f["traces/time"][:], data[:, 0])
        np.testing.assert_array_equal(f["traces/a"][:], data[:, 1])
        assert f["traces/flag"].dtype == np.dtype("i4")
        np.testing.assert_array_equal(f["traces/flag"][:], data[:, 2].astype("i4"))
        np.testing.assert_array_equal(f["learning/periods/y"][:], [2.0, 4.0, 6.0])
        assert f["learning/posterior/mean"].shape == (3, 2, 3)
        np.testing.assert_array_equal(f["learning/posterior/mean"][0], np.arange(6.0).reshape(2, 3))


def test_a_swmr_reader_sees_each_block_as_it_is_written(tmp_path):
    rec = Recorder(tmp_path / "r.h5", {"scenario": "x"})
    s = rec.stream("traces", [("time", "s")], block_rows=5)
    rec.start()
    with h5py.File(tmp_path / "r.h5", "r", swmr=True) as f:
        for block in range(3):
            for k in range(5):
                s.row()[:] = block * 5 + k
                s.commit()
            s.write()
            f["traces/time"].refresh()
            np.testing.assert_array_equal(f["traces/time"][:], np.arange(5.0 * (block + 1)))
    rec.close("complete")


def test_whole_chunk_blocks_and_a_partial_flush_in_between(tmp_path):
    """Full blocks go in as whole chunks; after a partial block (a flush mid-block) the
    blocks straddle chunks and take the ordinary path: every row is still in place."""
    rec = Recorder(tmp_path / "r.h5", {"scenario": "x"})
    rec.stream("traces", [("time", "s")], block_rows=1000)
    s = rec.stream("controller", [("time", "s"), ("n", "", "i8")], block_rows=64)
    assert s.chunk_rows == 64 and s.datasets[0].chunks == (64,)
    rec.start()
    k = 0
    for block in range(6):
        for _ in range(64 if block != 2 else 10):
            s.row()[:] = (k, k)
            k += 1
            if s.commit():
                s.write()
        if block == 2:
            rec.flush()  # what a stop or a sync does: the partial block is written
    rec.close("complete")
    with open_run(tmp_path / "r.h5") as f:
        np.testing.assert_array_equal(f["controller/time"][:], np.arange(float(k)))
        np.testing.assert_array_equal(f["controller/n"][:], np.arange(k))


def test_the_rbf_without_scipys_checks_is_pdists_to_the_bit():
    """`_rbf` against scikit-learn's way (pdist and squareform, then a unit diagonal), on
    random inputs of 1 to 6 dimensions and 2 to 24 points, some on a coarse grid (ties)."""
    rng = np.random.default_rng(5)
    for trial in range(400):
        n, d = int(rng.integers(2, 25)), int(rng.integers(1, 7))
        X = rng.random((n, d)) / np.exp(rng.uniform(np.log(0.05), np.log(5.0), d))
        if trial % 3 == 0:
            X = np.round(X, 1)
        ref = squareform(np.exp(-0.5 * pdist(X, metric="sqeuclidean")))
        np.fill_diagonal(ref, 1)
        assert _rbf(X).tobytes() == ref.tobytes(), (n, d)
