"""Bayesian optimisation with a GP and UCB, as scikit-optimize's ask/tell `Optimizer`.

The paper maximises J with UCB mu + beta*sigma. skopt minimises, so the optimiser sees
-J and uses LCB with kappa = beta: argmin (-mu) - beta*sigma = argmax mu + beta*sigma.
The surrogate is a GP with a squared-exponential (RBF) kernel, a signal variance and a
white-noise term (each beat's J is noisy); the inputs are normalised to [0, 1].
The first n_random points are drawn uniformly at random (seeded). `UCBOptimizer` is a
`icpwb.cosim.plugins.Learner`; it ignores the context and the info it is told.

`UCBOptimizer` computes what skopt's `Optimizer(base_estimator=make_gp(...),
acq_optimizer="sampling", acq_func="LCB")` computes, step for step (the same random
draws, the same marginal-likelihood search by L-BFGS-B, the same candidates), with the
kernel algebra written out for this one kernel: a learning run imports neither skopt nor
scikit-learn (0.8 s to import), nor runs their generic kernel code (most of each fit).
`SkoptUCBOptimizer` is the skopt original, kept as the reference the tests compare with.
"""
from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack, solve_triangular
from scipy.spatial.distance import cdist

from .io import Posterior

# make_gp's kernel: ConstantKernel(1.0, (1e-3, 1e3)) * RBF([0.3] * d, (0.05, 5.0))
# + WhiteKernel(1e-3, (1e-6, 1e0)); theta = log(signal variance, length scales, noise).
SIGNAL0, SIGNAL_BOUNDS = 1.0, (1e-3, 1e3)
LENGTH0, LENGTH_BOUNDS = 0.3, (0.05, 5.0)
NOISE0, NOISE_BOUNDS = 1e-3, (1e-6, 1e0)
JITTER = 1e-10  # GaussianProcessRegressor's alpha, added to the diagonal
N_RESTARTS = 1  # random restarts of the marginal-likelihood search


@dataclass(frozen=True)
class DimensionSettings:
    """GP-UCB settings for a d-dimensional theta (see `dimension_settings`)."""
    beta: float
    n_random: int
    length_bounds: tuple[float, float]
    n_candidates: int
    local_fraction: float


def dimension_settings(d: int) -> DimensionSettings:
    """The settings GP-UCB uses for d free parameters where the scenario gives none.

    d <= 2 is the paper's setting (beta 2, 5 random points, length scales 0.05-5 of the
    box, 2000 uniform candidates), bit for bit. Above 2 dimensions:
    * random points 2d + 1: the GP's marginal-likelihood search fits d + 2
      hyperparameters; with fewer points than that it cannot tell a short length scale
      from noise, and the first GP steps are then no better than random ones;
    * beta grows as sqrt(d/2): the confidence width of Srinivas et al. (2010, Theorem 1)
      is sqrt(2 log(|D| t^2 pi^2 / 6 delta)), and log |D| of a discretised box grows
      linearly with d; scaled so that d = 2 keeps the paper's 2;
    * the length-scale lower bound rises to 0.1 of the box: 13 random points in 6-D are
      about 0.65 apart (n^(-1/d)), and a length scale far below the data's spacing lets
      the GP explain each beat's noise by a spike, after which UCB only samples spikes;
    * the acquisition optimiser (random sampling, as skopt's `sampling`) uses 10000
      uniform candidates plus a quarter more drawn around the best point told so far
      (Gaussian, 0.1 of the box): uniform candidates alone lie 0.2 apart in 6-D, too
      coarse to refine an optimum that is narrower than that in some direction.
    """
    if d < 1:
        raise ValueError(f"theta needs at least one dimension, got {d}")
    if d <= 2:
        return DimensionSettings(2.0, 5, LENGTH_BOUNDS, 2000, 0.0)
    return DimensionSettings(2.0 * math.sqrt(d / 2.0), 2 * d + 1, (0.1, LENGTH_BOUNDS[1]), 10000, 0.25)


def make_gp(n_dims: int, seed: int):
    """The surrogate as a scikit-optimize GaussianProcessRegressor (for learners that
    want scikit-learn's API; `UCBOptimizer` uses `FastGP`, the same model)."""
    from skopt.learning import GaussianProcessRegressor
    from skopt.learning.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    kernel = (ConstantKernel(SIGNAL0, SIGNAL_BOUNDS) * RBF(length_scale=[LENGTH0] * n_dims,
                                                          length_scale_bounds=LENGTH_BOUNDS)
              + WhiteKernel(NOISE0, NOISE_BOUNDS))
    return GaussianProcessRegressor(kernel=kernel, normalize_y=True,
                                    n_restarts_optimizer=N_RESTARTS, random_state=seed)


_blas = None


def _one_blas_thread():
    """A context with one BLAS thread: on these small matrices more threads only
    contend, badly so on a loaded machine (skopt's fits were up to 10x slower). The
    controller is made once: finding the BLAS libraries costs more than the switch."""
    global _blas
    if _blas is None:
        try:
            from threadpoolctl import ThreadpoolController  # comes with scikit-learn
        except ImportError:  # then BLAS keeps its threads: slower, the same results
            return contextlib.nullcontext()
        _blas = ThreadpoolController()
    return _blas.limit(limits=1, user_api="blas")


# ------------------------------------------------------------------ the GP
# LAPACK's potrf/potrs directly: what scipy.linalg.cholesky/cho_solve call (the same
# bits), without their checks and array-API wrapping (a third of a likelihood evaluation).
def _cholesky(K: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor of K; LinAlgError if K is not positive definite."""
    L, info = lapack.dpotrf(K, lower=1, clean=1, overwrite_a=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"{info}-th leading minor not positive definite" if info > 0
                                    else f"illegal value in argument {-info} of dpotrf")
    return L


def _cho_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """K^-1 B for K = L L^T."""
    X, info = lapack.dpotrs(L, B, lower=1, overwrite_b=0)
    if info != 0:
        raise ValueError(f"illegal value in argument {-info} of dpotrs")
    return X


def _rbf(Xs: np.ndarray) -> np.ndarray:
    """exp(-d^2/2) between the rows of Xs (inputs already divided by the length scales)
    with a unit diagonal, as scikit-learn's RBF computes it, to the bit: the squared
    distances summed over the dimensions in order, as scipy's pdist sums them, without
    its argument checks (most of its cost at these sizes; tests/test_bo_speed_paths.py)."""
    diff = Xs[:, np.newaxis, :] - Xs[np.newaxis, :, :]
    diff *= diff
    d2 = diff[..., 0].copy()
    for k in range(1, diff.shape[2]):
        d2 += diff[..., k]
    d2 *= -0.5
    K = np.exp(d2, out=d2)
    np.fill_diagonal(K, 1)
    return K


class _Likelihood:
    """The log marginal likelihood of y (normalised) over inputs X and its gradient in
    theta, in the order of operations of scikit-learn's GaussianProcessRegressor with
    make_gp's kernel. What does not depend on theta (the squared input differences, the
    identity) is computed once per fit, not at each of the search's evaluations."""

    def __init__(self, X: np.ndarray, y: np.ndarray):
        self.X, self.n = X, X.shape[0]
        self.d2 = (X[:, np.newaxis, :] - X[np.newaxis, :, :]) ** 2
        self.eye = np.eye(self.n)
        self.y2 = y[:, np.newaxis]
        self.diag = np.diag_indices(self.n)

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        n, eye = self.n, self.eye
        c, ls, noise = np.exp(theta[0]), np.exp(theta[1:-1]), np.exp(theta[-1])
        R = _rbf(self.X / ls)
        d = len(ls)
        # K's gradient, laid out as np.dstack lays it out: (n, n, d + 2), C order
        K_gradient = np.empty((n, n, d + 2))
        np.multiply(c, R, out=K_gradient[:, :, 0])
        grad_ls = self.d2 / (ls ** 2)
        grad_ls *= R[..., np.newaxis]
        np.multiply(grad_ls, c, out=K_gradient[:, :, 1:d + 1])
        np.multiply(noise, eye, out=K_gradient[:, :, d + 1])
        K = K_gradient[:, :, 0] + K_gradient[:, :, d + 1]
        K[self.diag] += JITTER
        try:
            L = _cholesky(K)
        except np.linalg.LinAlgError:
            return -np.inf, np.zeros_like(theta)
        y2 = self.y2
        alpha = _cho_solve(L, y2)
        lml = -0.5 * np.einsum("ik,ik->k", y2, alpha)
        lml -= np.log(np.diag(L)).sum()
        lml -= n / 2 * np.log(2 * np.pi)
        inner = np.einsum("ik,jk->ijk", alpha, alpha)
        inner -= _cho_solve(L, eye)[..., np.newaxis]
        grad = 0.5 * np.einsum("ijl,jik->kl", inner, K_gradient)
        return lml.sum(axis=-1), grad.sum(axis=-1)


def _log_marginal_likelihood(theta: np.ndarray, X: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Log marginal likelihood of y (normalised) and its gradient in theta (`_Likelihood`)."""
    return _Likelihood(X, y)(theta)


class FastGP:
    """make_gp's GP (normalize_y, one random restart seeded with `seed`) for inputs in
    [0, 1]^d: fit and predict give skopt's numbers without its machinery."""

    def __init__(self, n_dims: int, seed: int, length_bounds: tuple[float, float] = LENGTH_BOUNDS):
        self.seed = seed
        self.length_bounds = length_bounds
        self.theta0 = np.log(np.hstack([SIGNAL0, [np.clip(LENGTH0, *length_bounds)] * n_dims, NOISE0]))
        self.bounds = np.log(np.vstack([SIGNAL_BOUNDS, *[length_bounds] * n_dims, NOISE_BOUNDS]))
        self.theta: np.ndarray | None = None

    def _search(self, objective, theta0: np.ndarray) -> tuple[np.ndarray, float]:
        from scipy.optimize import minimize  # only a run that learns pays for the import

        res = minimize(objective, theta0, method="L-BFGS-B", jac=True, bounds=self.bounds)
        return res.x, res.fun

    def fit(self, X: np.ndarray, y: np.ndarray) -> "FastGP":
        X, y = np.asarray(X, dtype=float), np.asarray(y, dtype=float)
        self.y_mean = np.mean(y, axis=0)
        std = np.std(y, axis=0)
        self.y_std = std if std != 0.0 else 1.0
        yn = (y - self.y_mean) / self.y_std

        likelihood = _Likelihood(X, yn)

        def objective(theta):
            lml, grad = likelihood(theta)
            return -lml, -grad

        rng = np.random.RandomState(self.seed)  # scikit-learn reseeds at every fit
        optima = [self._search(objective, self.theta0)]
        for _ in range(N_RESTARTS):
            optima.append(self._search(objective, rng.uniform(self.bounds[:, 0], self.bounds[:, 1])))
        self.theta = optima[int(np.argmin([f for _, f in optima]))][0]
        self._precompute(X, yn)
        return self

    def _precompute(self, X: np.ndarray, yn: np.ndarray) -> None:
        """What prediction needs: the Cholesky factor, alpha and K^-1 (as skopt does)."""
        self.c, self.ls, self.noise = (np.exp(self.theta[0]), np.exp(self.theta[1:-1]),
                                       np.exp(self.theta[-1]))
        n = X.shape[0]
        K = np.full((n, n), self.c) * _rbf(X / self.ls) + self.noise * np.eye(n)
        K[np.diag_indices_from(K)] += JITTER
        L = _cholesky(K)
        self.X_train, self.alpha = X, _cho_solve(L, yn)
        L_inv = solve_triangular(L.T, np.eye(n))
        self.K_inv = L_inv.dot(L_inv.T)

    def predict(self, X: np.ndarray, return_std: bool = False):
        """Posterior mean (and std, including the noise term) at the rows of X."""
        X = np.asarray(X, dtype=float)
        K_trans = np.full((X.shape[0], self.X_train.shape[0]), self.c) * np.exp(
            -0.5 * cdist(X / self.ls, self.X_train / self.ls, metric="sqeuclidean"))
        mean = self.y_std * K_trans.dot(self.alpha) + self.y_mean
        if not return_std:
            return mean
        var = np.full(X.shape[0], self.c) + np.full(X.shape[0], self.noise)
        var -= np.einsum("ki,kj,ij->k", K_trans, K_trans, self.K_inv)
        var[var < 0] = 0.0  # round-off
        return mean, np.sqrt(var * self.y_std ** 2)


# ------------------------------------------------------------------ the search space
class _Box:
    """Real dimensions normalised to [0, 1], sampled and mapped as skopt's Space of
    Real(low, high, transform='normalize') does (so the same seed draws the same points)."""

    def __init__(self, bounds: Sequence[tuple[float, float]]):
        self.low = np.array([float(lo) for lo, _ in bounds])
        self.high = np.array([float(hi) for _, hi in bounds])
        self.top = np.nextafter(1.0, 2.0)  # skopt samples [0, 1] inclusive

    def rvs(self, n: int, rng: np.random.RandomState) -> np.ndarray:
        """n points (rows, original units); one dimension's draws after the other's."""
        cols = [np.clip(rng.uniform(0.0, 1.0, n) * self.top * (hi - lo) + lo, lo, hi)
                for lo, hi in zip(self.low, self.high)]
        return np.column_stack(cols)

    def transform(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(-1, len(self.low))
        return (X - self.low) / (self.high - self.low)

    def inverse_transform(self, Xt: np.ndarray) -> list[float]:
        return np.clip(Xt * (self.high - self.low) + self.low, self.low, self.high).tolist()

    def check(self, x: Sequence[float]) -> None:
        if len(x) != len(self.low) or not all(lo <= v <= hi for v, lo, hi in zip(x, self.low, self.high)):
            raise ValueError(f"point {list(x)} is not within the bounds "
                             f"{list(zip(self.low.tolist(), self.high.tolist()))}")


class UCBOptimizer:
    """Ask/tell over box bounds; maximises J. The GP is refitted once per tell (when the
    data change); ask and posterior reuse that fit."""

    def __init__(self, bounds: list[tuple[float, float]], beta: float = 2.0, n_random: int = 5,
                 seed: int = 0, n_candidates: int = 2000,
                 length_bounds: tuple[float, float] = LENGTH_BOUNDS, local_fraction: float = 0.0):
        """local_fraction: extra candidates, as a fraction of n_candidates, drawn around
        the best point told (0: skopt's uniform sampling only)."""
        self.bounds, self.beta, self.n_random, self.n_candidates = bounds, beta, n_random, n_candidates
        self.local_fraction = local_fraction
        self.space = _Box(bounds)
        self.rng = np.random.RandomState(seed)  # initial points and candidates, as skopt
        self.gp = FastGP(len(bounds), seed, length_bounds)
        self.model: FastGP | None = None  # the fit of the last tell
        self.next_x: list[float] | None = None
        self.X: list[list[float]] = []
        self.J: list[float] = []

    def ask(self, context: Mapping[str, float] | None = None) -> list[float]:
        if len(self.J) < self.n_random or self.model is None:
            return [float(v) for v in self.space.rvs(1, self.rng)[0]]
        x = self.next_x
        if min(sum(abs(a - b) for a, b in zip(x, xi)) for xi in self.X) <= 1e-8:
            # Told already: a random point instead, as skopt's avoid_duplicates does.
            x = self.space.rvs(1, self.rng)[0].tolist()
            warnings.warn(f"The objective has been evaluated at point {self.next_x} before, "
                          f"using random point {x}")
        return [float(v) for v in x]

    def tell(self, theta: list[float], context: Mapping[str, float] | None, J: float,
             info: Mapping[str, float] | None = None) -> None:
        theta = [float(v) for v in theta]
        self.space.check(theta)
        self.X.append(theta)
        self.J.append(float(J))
        if len(self.J) >= self.n_random:
            with _one_blas_thread():
                self._fit_and_acquire()

    def _fit_and_acquire(self) -> None:
        """Fit the GP to (X, -J) and pick the LCB minimiser among fresh random candidates."""
        y = [-j for j in self.J]
        self.model = FastGP(len(self.bounds), self.gp.seed, self.gp.length_bounds).fit(
            self.space.transform(self.X), y)
        cand = self.space.transform(self.space.rvs(self.n_candidates, self.rng))
        n_local = int(round(self.local_fraction * self.n_candidates))
        if n_local:
            best = self.space.transform(self.best[0])
            local = np.clip(best + 0.1 * self.rng.standard_normal((n_local, len(self.bounds))), 0.0, 1.0)
            cand = np.vstack([cand, local])
        mu, std = self.model.predict(cand, return_std=True)
        best = np.clip(cand[np.argmin(mu - self.beta * std)], 0.0, 1.0)
        self.next_x = self.space.inverse_transform(best.reshape(1, -1))[0]

    def state(self) -> dict:
        out: dict = {"told": len(self.J)}
        if self.J:
            x, J = self.best
            out |= {"best_theta": [float(v) for v in x], "best_J": J}
        return out

    @property
    def best(self) -> tuple[list[float], float]:
        i = int(np.argmax(self.J))
        return self.X[i], self.J[i]

    def posterior(self, grid_x: np.ndarray, grid_y: np.ndarray) -> Posterior | None:
        """The current GP over a grid (None until a GP has been fitted); the learning loop
        stores it when a learner has this method."""
        if self.model is None:
            return None
        gx, gy = np.meshgrid(grid_x, grid_y)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        if len(self.bounds) > 2:  # a slice through the best point, its other parameters held
            rest = np.broadcast_to(np.asarray(self.best[0][2:], float), (len(pts), len(self.bounds) - 2))
            pts = np.column_stack([pts, rest])
        with _one_blas_thread():
            mu, sd = self.model.predict(self.space.transform(pts), return_std=True)
        mean, std = -mu.reshape(gx.shape), sd.reshape(gx.shape)  # back to J
        return Posterior(mean, std, mean + self.beta * std)


class SkoptUCBOptimizer(UCBOptimizer):
    """The same learner on scikit-optimize's Optimizer (the reference: slower, and its
    import costs most of a second)."""

    def __init__(self, bounds: list[tuple[float, float]], beta: float = 2.0, n_random: int = 5,
                 seed: int = 0, n_candidates: int = 2000):
        from skopt import Optimizer

        super().__init__(bounds, beta, n_random, seed, n_candidates)
        self.opt = Optimizer(bounds, base_estimator=make_gp(len(bounds), seed),
                             n_initial_points=n_random, initial_point_generator="random",
                             acq_func="LCB", acq_func_kwargs={"kappa": beta},
                             acq_optimizer="sampling",
                             acq_optimizer_kwargs={"n_points": n_candidates},
                             random_state=seed)

    def ask(self, context: Mapping[str, float] | None = None) -> list[float]:
        return [float(v) for v in self.opt.ask()]

    def tell(self, theta: list[float], context: Mapping[str, float] | None, J: float,
             info: Mapping[str, float] | None = None) -> None:
        self.X.append(list(theta))
        self.J.append(float(J))
        self.opt.tell(list(theta), -float(J))

    def posterior(self, grid_x: np.ndarray, grid_y: np.ndarray) -> Posterior | None:
        if not self.opt.models:
            return None
        gx, gy = np.meshgrid(grid_x, grid_y)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        mu, sd = self.opt.models[-1].predict(self.opt.space.transform(pts.tolist()), return_std=True)
        mean, std = -mu.reshape(gx.shape), sd.reshape(gx.shape)
        return Posterior(mean, std, mean + self.beta * std)
