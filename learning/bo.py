"""Bayesian optimisation with a GP and UCB, as scikit-optimize's ask/tell `Optimizer`.

The paper maximises J with UCB mu + beta*sigma. skopt minimises, so the optimiser sees
-J and uses LCB with kappa = beta: argmin (-mu) - beta*sigma = argmax mu + beta*sigma.
The surrogate is a GP with a squared-exponential (RBF) kernel, a signal variance and a
white-noise term (each beat's J is noisy); skopt normalises the inputs to [0, 1].
The first n_random points are drawn uniformly at random (seeded). `UCBOptimizer` is a
`cosim.plugins.Learner`; it ignores the context and the info it is told.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from skopt import Optimizer
from skopt.learning import GaussianProcessRegressor
from skopt.learning.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from .io import Posterior


def make_gp(n_dims: int, seed: int) -> GaussianProcessRegressor:
    kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * RBF(length_scale=[0.3] * n_dims,
                                                     length_scale_bounds=(0.05, 5.0))
              + WhiteKernel(1e-3, (1e-6, 1e0)))
    return GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=1,
                                    random_state=seed)


class UCBOptimizer:
    """Ask/tell over box bounds; maximises J."""

    def __init__(self, bounds: list[tuple[float, float]], beta: float = 2.0, n_random: int = 5,
                 seed: int = 0, n_candidates: int = 2000):
        self.bounds, self.beta = bounds, beta
        self.opt = Optimizer(bounds, base_estimator=make_gp(len(bounds), seed),
                             n_initial_points=n_random, initial_point_generator="random",
                             acq_func="LCB", acq_func_kwargs={"kappa": beta},
                             acq_optimizer="sampling",
                             acq_optimizer_kwargs={"n_points": n_candidates},
                             random_state=seed)
        self.X: list[list[float]] = []
        self.J: list[float] = []

    def ask(self, context: Mapping[str, float] | None = None) -> list[float]:
        return [float(v) for v in self.opt.ask()]

    def tell(self, theta: list[float], context: Mapping[str, float] | None, J: float,
             info: Mapping[str, float] | None = None) -> None:
        self.X.append(list(theta))
        self.J.append(float(J))
        self.opt.tell(list(theta), -float(J))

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
        if not self.opt.models:
            return None
        gx, gy = np.meshgrid(grid_x, grid_y)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        model = self.opt.models[-1]
        mu, sd = model.predict(self.opt.space.transform(pts.tolist()), return_std=True)
        mean, std = -mu.reshape(gx.shape), sd.reshape(gx.shape)  # back to J
        return Posterior(mean, std, mean + self.beta * std)
