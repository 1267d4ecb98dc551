"""Learner plug-ins: the scenario's `learning` section -> Algorithm 1 around the controller.

`EpisodicLearnerPlugin` validates the section (`LearningOptions`), checks it against the
plant, and wraps a controller that supports learning in `LearningController` (baseline,
settling, scoring, final run). The optimiser inside is whatever `make_learner` returns;
`GPUCBPlugin` (entry point `gp_ucb`, the default) makes the paper's GP-UCB
(icpwb.learning.bo: scikit-optimize's numbers in numpy and scipy).

A third party's optimiser reuses the whole loop by overriding `make_learner` only. It
returns a `icpwb.cosim.plugins.Learner` over theta = [delay_s, magnitude_mm]; an optional
`posterior(grid_delay, grid_magnitude) -> icpwb.learning.io.Posterior | None` is stored for
Fig. 5. For example::

    from icpwb.learning.plugin import EpisodicLearnerPlugin

    class RandomSearch(EpisodicLearnerPlugin):
        def make_learner(self, options, seed):
            return MyRandomLearner([options.delay_s, options.magnitude_mm], seed)

    # pyproject.toml of its package:
    # [project.entry-points."icpwb.learners"]
    # random_search = "mypkg.learners:RandomSearch"

and a scenario picks it with `learning: {learner: random_search, iterations: 20, ...}`.
Options of its own go into a subclass of `LearningOptions` set as `options_model`.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import Field, model_validator

from icpwb.cosim.plugins import Controller, Learner, LearnerPlugin, RunContext, learnable
from icpwb.cosim.config.scenario import Count, Finite, Strict

from . import bo  # numpy/scipy only: imported with the plug-in, preloadable
from .loop import LearningController


class LearningOptions(Strict):
    iterations: Count = Field(20, ge=1, le=200)
    random_points: Count = Field(5, ge=1)
    beta: Finite = Field(2.0, gt=0.0)
    cost_lambda: Finite = Field(1.0, ge=0.0)
    delay_s: tuple[Finite, Finite] = (0.0, 0.2)
    magnitude_mm: tuple[Finite, Finite] = (0.2, 1.25)
    periods: Count = Field(5, ge=1)
    epsilon_mm: Finite = Field(0.01, gt=0.0)
    max_settle_periods: Count = Field(30, ge=1)
    baseline_periods: Count = Field(5, ge=1)
    final_periods: Count = Field(10, ge=1)
    rest_periods: Count = Field(
        3, ge=0, description="beats parked at the baseline before each iteration after the "
        "first: the rest mean that iteration's mean is judged against (the first beat, still "
        "finishing the last pulse, is not measured; with 0 or 1 none is, and the initial "
        "baseline stays the reference)")
    energy: Literal["sum", "mean", "mean_shift"] = Field(
        "mean_shift", description="E of the cost: sum or mean of p_i^2, or the mean's shift squared")

    @model_validator(mode="after")
    def _bounds(self):
        for name in ("delay_s", "magnitude_mm"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: lower bound {lo} must be below upper bound {hi}")
        if self.random_points > self.iterations:
            raise ValueError("random_points must not exceed iterations")
        return self


def _check_position(options: LearningOptions, ctx: RunContext, baseline_mm: float) -> None:
    lim = ctx.limits.get("position")
    hi = options.magnitude_mm[1]
    if lim is not None and lim.max is not None and baseline_mm + hi > lim.max:
        raise ValueError(f"learning.magnitude_mm: upper bound {hi} mm breaks the position "
                         f"limit {lim.max} mm")


class EpisodicLearnerPlugin(LearnerPlugin):
    """Algorithm 1 with the learner of `make_learner` (override it)."""

    options_model = LearningOptions

    def make_learner(self, options: LearningOptions, seed: int) -> Learner:
        raise NotImplementedError

    def check(self, options: LearningOptions, ctx: RunContext) -> None:
        ctx.roles.require("icp", "learning")
        # The pulse baseline is the controller's (known at attach): here only what no
        # baseline at or above the position limit's minimum can satisfy.
        lim = ctx.limits.get("position")
        _check_position(options, ctx, max(lim.min or 0.0, 0.0) if lim is not None else 0.0)

    def attach(self, controller: Controller, options: LearningOptions,
               ctx: RunContext) -> Controller:
        learnable(controller, "learning")
        _check_position(options, ctx, controller.shape.baseline_mm)
        return self.wrap(controller, options, ctx, lambda: self.make_learner(options, ctx.seed))

    def wrap(self, controller: Controller, options: LearningOptions, ctx: RunContext,
             make_learner) -> Controller:
        """The loop around the (checked) controller: Algorithm 1; a plug-in may use another."""
        return LearningController(controller, options, make_learner,
                                  ctx.roles.require("icp", "learning"), say=ctx.say)

    def summary_lines(self, summary: Mapping[str, Any]) -> list[str]:
        """The final run at theta_best against the baseline (nothing before it ran)."""
        learning, icp = summary.get("learning") or {}, summary.get("icp") or {}
        nan = float("nan")
        if "amplification" not in icp:
            return []
        tb = learning.get("theta_best", {})
        return [f"ICP baseline: mean {icp['baseline_mean_mmHg']:.3f} mmHg, peak-to-peak "
                f"{icp['baseline_p2p_mmHg']:.3f} mmHg; actuated: mean "
                f"{icp['actuated_mean_mmHg']:.3f} mmHg, peak-to-peak {icp['actuated_p2p_mmHg']:.3f} mmHg",
                f"amplification {icp['amplification']:.3f}"
                f"{_part(icp, 'amplification_amp', ' (AMP {:.3f})')}, "
                f"max mean increase {icp['max_mean_increase_pct']:.2f} %"
                f"{_part(icp, 'max_mean_increase_vs_rest_pct', ' ({:.2f} % against the rest before it)')}, "
                f"after {learning.get('iterations')} "
                f"iterations; best delay {tb.get('delay_s', nan):.3f} s, magnitude "
                f"{tb.get('magnitude_mm', nan):.3f} mm"]


def _part(block: Mapping[str, Any], key: str, text: str) -> str:
    """`text` formatted with block[key]; empty where the key is missing or null."""
    value = block.get(key)
    return "" if value is None else text.format(value)


class GPUCBPlugin(EpisodicLearnerPlugin):
    """The paper's GP-UCB (icpwb.learning.bo)."""

    def make_learner(self, options: LearningOptions, seed: int) -> Learner:
        return bo.UCBOptimizer([tuple(options.delay_s), tuple(options.magnitude_mm)],
                            beta=options.beta, n_random=options.random_points, seed=seed)
