"""Learner plug-ins: the scenario's `learning` section -> Algorithm 1 around the controller.

`EpisodicLearnerPlugin` validates the section (`LearningOptions`), checks it against the
plant, and wraps a controller that supports learning in `LearningController` (baseline,
settling, scoring, final run). The optimiser inside is whatever `make_learner` returns;
`GPUCBPlugin` (entry point `gp_ucb`, the default) makes the paper's GP-UCB
(icpwb.learning.bo: scikit-optimize's numbers in numpy and scipy).

A third party's optimiser reuses the whole loop by overriding `make_learner` only. It
returns a `icpwb.cosim.plugins.Learner` over theta = [delay_s, magnitude_mm] (a plug-in
that sets `shape_learning` gets any subset of the pulse's parameters, `options.bounds()`
in the order of `options.free_parameters()`, and any waveform `targets`); an optional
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

from pydantic import BaseModel, ConfigDict, Field, model_validator

from icpwb.cosim.plugins import Controller, Learner, LearnerPlugin, RunContext, learnable
from icpwb.cosim.config.scenario import Count, Finite, Strict

from . import bo  # numpy/scipy only: imported with the plug-in, preloadable
from .cost import PAPER_TARGETS, Target
from .loop import LearningController

# The pulse parameters a learner may set (icpwb.control.reference.PulseShape), in the
# order of theta; the paper's two first.
PULSE_PARAMETERS = ("delay_s", "magnitude_mm", "rise_s", "up_s", "fall_s", "neg_magnitude_mm")
PAPER_PARAMETERS = ("delay_s", "magnitude_mm")


class TargetSpec(BaseModel):
    """One waveform term of the cost (icpwb.learning.cost.Target)."""
    model_config = ConfigDict(extra="forbid")
    metric: Literal["p2p", "amp", "p2_p1"] = Field(
        description="p2p, amp (multiples of the baseline's) or p2_p1 (absolute)")
    value: Finite = Field(gt=0.0)
    weight: Finite = Field(1.0, gt=0.0)


class LearningOptions(Strict):
    iterations: Count = Field(20, ge=1, le=200)
    random_points: Count = Field(5, ge=1)
    beta: Finite = Field(2.0, gt=0.0)
    cost_lambda: Finite = Field(0.1, ge=0.0)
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
    energy: Literal["sum", "mean", "mean_shift", "mean_rise"] = Field(
        "mean_rise", description="E of the cost: sum or mean of p_i^2, the mean's shift squared, "
        "or its rise in % weighed by the baseline amplitude")
    targets: list[TargetSpec] | None = Field(
        None, min_length=1, description="waveform terms of the cost; default: p2p 2.0 (the paper)")
    learn: list[str] = Field(list(PAPER_PARAMETERS), min_length=1,
                             description=f"pulse parameters learnt, any of {', '.join(PULSE_PARAMETERS)}")
    rise_s: tuple[Finite, Finite] | None = None
    up_s: tuple[Finite, Finite] | None = None
    fall_s: tuple[Finite, Finite] | None = None
    neg_magnitude_mm: tuple[Finite, Finite] | None = None

    @model_validator(mode="after")
    def _bounds(self):
        unknown = [n for n in self.learn if n not in PULSE_PARAMETERS]
        if unknown:
            raise ValueError(f"learn: unknown pulse parameter '{unknown[0]}' (one of "
                             f"{', '.join(PULSE_PARAMETERS)})")
        if len(set(self.learn)) != len(self.learn):
            raise ValueError(f"learn: a parameter is listed twice in {self.learn}")
        for name in PULSE_PARAMETERS:
            b = getattr(self, name)
            if b is None:
                if name in self.learn:
                    raise ValueError(f"learn: {name} is learnt but has no bounds "
                                     f"(set learning.{name}: [low, high])")
                continue
            if name not in self.learn and name not in PAPER_PARAMETERS:
                raise ValueError(f"{name}: bounds given but {name} is not in learn {self.learn}")
            lo, hi = b
            if not lo < hi:
                raise ValueError(f"{name}: lower bound {lo} must be below upper bound {hi}")
            if lo < 0 or (name in ("rise_s", "fall_s") and lo <= 0):
                raise ValueError(f"{name}: lower bound {lo} must be "
                                 f"{'> 0' if name in ('rise_s', 'fall_s') else '>= 0'}")
        if self.random_points > self.iterations:
            raise ValueError("random_points must not exceed iterations")
        return self

    def free_parameters(self) -> tuple[str, ...]:
        """The learnt pulse parameters, in theta's order (PULSE_PARAMETERS')."""
        return tuple(n for n in PULSE_PARAMETERS if n in self.learn)

    def bounds(self) -> list[tuple[float, float]]:
        """Box bounds of theta, one (low, high) per free parameter."""
        return [tuple(float(v) for v in getattr(self, n)) for n in self.free_parameters()]

    def cost_targets(self) -> tuple[Target, ...]:
        """The waveform terms of the cost (the paper's when none are given)."""
        if self.targets is None:
            return PAPER_TARGETS
        return tuple(Target(t.metric, t.value, t.weight) for t in self.targets)


def _check_position(options: LearningOptions, ctx: RunContext, baseline_mm: float) -> None:
    lim = ctx.limits.get("position")
    hi = options.magnitude_mm[1]
    if lim is not None and lim.max is not None and baseline_mm + hi > lim.max:
        raise ValueError(f"learning.magnitude_mm: upper bound {hi} mm breaks the position "
                         f"limit {lim.max} mm")
    # The dip goes below the baseline: checked against the controller's baseline only (at
    # check time the baseline passed is the limit's minimum itself, which no dip fits).
    if "neg_magnitude_mm" in options.learn and lim is not None and lim.min is not None and \
            baseline_mm > lim.min and baseline_mm - options.neg_magnitude_mm[1] < lim.min:
        raise ValueError(f"learning.neg_magnitude_mm: upper bound {options.neg_magnitude_mm[1]} mm "
                         f"breaks the position limit {lim.min} mm")


class EpisodicLearnerPlugin(LearnerPlugin):
    """Algorithm 1 with the learner of `make_learner` (override it). A plug-in whose
    learner takes any `options.bounds()` and whose loop scores any `targets` sets
    `shape_learning`; the others learn the paper's (delay_s, magnitude_mm) on the paper's
    cost only, and refuse another `learn` or `targets`."""

    options_model = LearningOptions
    shape_learning = False

    def make_learner(self, options: LearningOptions, seed: int) -> Learner:
        raise NotImplementedError

    def check(self, options: LearningOptions, ctx: RunContext) -> None:
        ctx.roles.require("icp", "learning")
        if not self.shape_learning:
            if options.free_parameters() != PAPER_PARAMETERS:
                raise ValueError(f"learning.learn: this learner learns {list(PAPER_PARAMETERS)} "
                                 f"only, got {options.learn}")
            if options.targets is not None:
                raise ValueError("learning.targets: this learner scores the paper's cost only "
                                 "(leave targets out)")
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
                f"{tb.get('magnitude_mm', nan):.3f} mm"] + self._shape_lines(icp, tb)

    @staticmethod
    def _shape_lines(icp: Mapping[str, Any], theta_best: Mapping[str, float]) -> list[str]:
        """The final waveform's shape, where the run learnt more than the paper's pulse
        or scored P2/P1."""
        if icp.get("actuated_p2_p1") is None and len(theta_best) <= 2:
            return []
        fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
        return [f"P2/P1 {fmt(icp.get('baseline_p2_p1'))} -> {fmt(icp.get('actuated_p2_p1'))}; "
                "theta_best " + ", ".join(f"{k} {v:.3f}" for k, v in theta_best.items())]


def _part(block: Mapping[str, Any], key: str, text: str) -> str:
    """`text` formatted with block[key]; empty where the key is missing or null."""
    value = block.get(key)
    return "" if value is None else text.format(value)


class GPUCBPlugin(EpisodicLearnerPlugin):
    """The paper's GP-UCB (icpwb.learning.bo), over any subset of the pulse parameters;
    beta and random_points not given in the scenario follow the dimension
    (bo.dimension_settings), as do the length-scale bounds and the candidates."""

    shape_learning = True

    def make_learner(self, options: LearningOptions, seed: int) -> Learner:
        bounds = options.bounds()
        given = options.model_fields_set
        dims = bo.dimension_settings(len(bounds))
        return bo.UCBOptimizer(bounds,
                               beta=options.beta if "beta" in given else dims.beta,
                               n_random=options.random_points if "random_points" in given
                               else min(dims.n_random, options.iterations),
                               seed=seed, n_candidates=dims.n_candidates,
                               length_bounds=dims.length_bounds, local_fraction=dims.local_fraction)
