"""The tracking controllers as plug-ins: entry points `pid`, `mpc`, `offset_free_mpc` of
the group icpwb.controllers (see icpwb.cosim.plugins).

Each validates `controller.options` (`TrackingOptions`) and the scenario's `reference`
section (`ReferenceSpec`), checks the pulse against the position limit, and builds a
`TrackingController` around its own strategy; `offset_free_mpc` builds the
`LearnableTrackingController`, which a learner can drive.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator

from icpwb.cosim.plugins import ControllerIO, ControllerPlugin, RunContext

from .model import IdentifiedModel
from .mpc import Limits
from .reference import PulseShape
from .tracking import (Floor, LearnableTrackingController, MPCStrategy, OffsetFreeStrategy,
                       PIDStrategy, Strategy, TrackingController)

# Strict numbers: YAML's `true` is no 1, and an infinite gain or time is a typo.
Real = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Whole = Annotated[int, Field(strict=True)]
Pole = Annotated[float, Field(strict=True, gt=-1.0, lt=1.0)]  # a stable observer pole


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ReferenceSpec(_Section):
    """The scenario's `reference` section: the pulse of one beat (icpwb.control.reference)."""

    baseline_mm: Real = Field(0.63, ge=0.0)
    delay_s: Real = Field(0.06, ge=0.0, le=1.0)
    rise_s: Real = Field(0.06, gt=0.0, le=1.0)
    up_s: Real = Field(0.04, ge=0.0, le=1.0)
    fall_s: Real = Field(0.06, gt=0.0, le=1.0)
    magnitude_mm: Real = Field(1.0, ge=0.0)
    neg_magnitude_mm: Real = Field(0.0, ge=0.0)
    down_s: Real = Field(0.05, ge=0.0, le=1.0)
    # seconds: the timings above hold at any heart rate (the paper's); rr: they hold at
    # RR = rr_ref_s and scale with the RR estimate (icpwb.control.tracking).
    timing: Literal["seconds", "rr"] = "seconds"
    rr_ref_s: Real = Field(1.0, gt=0.1, le=3.0)

    def shape(self) -> PulseShape:
        return PulseShape(**self.model_dump(exclude={"timing", "rr_ref_s"}))


class TrackingOptions(_Section):
    """`controller.options` of the tracking controllers; each kind reads what it uses."""

    kind: ClassVar[str] = "tracking"  # named in the error for a missing model
    model: str | None = Field(None, validate_default=True,
                              description="identified model JSON, relative to the scenario")
    horizon: Whole = Field(15, ge=1, le=200)  # MPC ticks; also the reference preview
    disturbance: Literal["input", "output"] = "input"
    observer_poles: tuple[Pole, Pole, Pole] = (0.1, 0.15, 0.2)  # of [x; d]
    state_poles: tuple[Pole, Pole] = (0.5, 0.55)  # of x, for the MPC without disturbance model
    periodic_memory: StrictBool = True
    memory_lag: Whole = Field(2, ge=0, le=100)  # ticks
    memory_gain: Real = Field(0.5, gt=0.0, le=1.0)
    memory_on_change: Literal["reshape", "keep", "clear"] = "reshape"  # at a new pulse shape
    # phase: the memory follows the RR estimate (resampled when it changes); ticks: indexed
    # by ticks since the trigger only (the paper's, for a constant rate)
    memory_index: Literal["phase", "ticks"] = "phase"
    # The MPC's plan stays above the pulse's trough less undershoot_mm (null: only the
    # position limit), judged brake_lead_s ahead at the predicted speed (icpwb.control.tracking.Floor).
    undershoot_mm: Real | None = Field(0.0, ge=0.0)
    brake_lead_s: Real = Field(0.006, ge=0.0, le=0.1)
    # Divergence guard: tracking error [mm] beyond which the memory is dropped (null: none).
    guard_mm: Real | None = Field(None, gt=0.0)
    # The MPC plans within this fraction of the velocity limit: the identified model's
    # velocity state is a per-tick quantity that can read well below the plant's peak
    # velocity (docs/figures.md, the constrained scenario), a back-off makes up for it.
    velocity_backoff: Real = Field(1.0, gt=0.0, le=1.0)
    # MPCs: count the ticks each constraint is active at the QP's solution (summary:
    # controller.active_ticks); off by default, it costs about half a QP solve a tick.
    count_active: StrictBool = False
    pid_tau_c: Real = Field(0.1, gt=0.0, le=10.0)  # s, closed-loop time constant
    solver: Literal["daqp", "osqp"] = "daqp"

    def floor(self) -> Floor:
        return Floor(self.undershoot_mm, self.brake_lead_s)

    @field_validator("model")
    @classmethod
    def _model_given(cls, v: str | None) -> str:
        if not v:
            raise ValueError(f"the {cls.kind} controller needs an identified model file "
                             f"(make one with `icpwb identify`)")
        return v

    @field_validator("observer_poles", "state_poles")
    @classmethod
    def _distinct(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(set(v)) < len(v):  # one measured output: each pole can be placed once
            raise ValueError(f"poles {list(v)} must differ from each other")
        return v


class PIDOptions(TrackingOptions):
    kind: ClassVar[str] = "pid"


class MPCOptions(TrackingOptions):
    kind: ClassVar[str] = "mpc"


class OffsetFreeMPCOptions(TrackingOptions):
    kind: ClassVar[str] = "offset_free_mpc"


def _box(ctx: RunContext, name: str) -> tuple[float, float]:
    """The MPC's bounds from a limit; unbounded where the scenario sets none."""
    lim = ctx.limits.get(name)
    lo = None if lim is None else lim.min
    hi = None if lim is None else lim.max
    return (-float("inf") if lo is None else lo, float("inf") if hi is None else hi)


def _active_line(active: Mapping[str, Any] | None) -> list[str]:
    """The MPC's active constraints (icpwb.control.mpc.CondensedMPC.active_ticks), if any were."""
    if not active or not active.get("solves"):
        return []
    parts = [f"{name.replace('_', ' ')} {c['horizon']}/{c['first']}"
             for name, c in active.items() if name != "solves" and c["horizon"]]
    return [f"active constraints, ticks over the horizon/at the first step, of {active['solves']}: "
            + (", ".join(parts) or "none")]


class TrackingPlugin(ControllerPlugin):
    """What the three kinds share; a subclass names its kind and makes its strategy."""

    kind: ClassVar[str]
    reference_model = ReferenceSpec
    controller_class: ClassVar[type[TrackingController]] = TrackingController

    def strategy(self, model: IdentifiedModel, options: TrackingOptions, limits: Limits,
                 shape: PulseShape, dt: float) -> Strategy:
        raise NotImplementedError

    def check(self, options: TrackingOptions | None, reference: ReferenceSpec | None,
              ctx: RunContext) -> None:
        lim = ctx.limits.get("position")
        if reference is None or lim is None:
            return
        r = reference
        if lim.max is not None and r.baseline_mm + r.magnitude_mm > lim.max:
            raise ValueError(f"reference.magnitude_mm: baseline {r.baseline_mm} + magnitude "
                             f"{r.magnitude_mm} = {r.baseline_mm + r.magnitude_mm:.4g} mm breaks "
                             f"the position limit {lim.max} mm")
        if lim.min is not None and r.baseline_mm - r.neg_magnitude_mm < lim.min:
            raise ValueError(f"reference.neg_magnitude_mm: baseline {r.baseline_mm} - "
                             f"{r.neg_magnitude_mm} is below the position limit {lim.min} mm")

    def build(self, options: TrackingOptions, reference: ReferenceSpec | None, io: ControllerIO,
              ctx: RunContext) -> TrackingController:
        who = f"the {self.kind} controller"
        measurements = io.measurements or [ctx.roles.require("position", who),
                                           ctx.roles.require("ecg", who)]
        if len(measurements) != 2:
            raise ValueError(f"controller.measurements: {who} reads [position, ecg], "
                             f"got {measurements}")
        actuator = io.actuator or ctx.roles.require("current", who)
        model = IdentifiedModel.load(ctx.path(options.model))
        if abs(model.dt - ctx.period) > 1e-12:
            raise ValueError(f"the identified model has dt={model.dt} s but the controller "
                             f"period is {ctx.period} s")
        shape = reference.shape() if reference is not None else PulseShape()
        vel = tuple(options.velocity_backoff * v for v in _box(ctx, "velocity"))
        limits = Limits(pos=_box(ctx, "position"), vel=vel, u=_box(ctx, "current"))
        strategy = self.strategy(model, options, limits, shape, ctx.period)
        if options.count_active and hasattr(strategy, "mpc"):
            strategy.mpc.count_active = True
        timing, rr_ref = (reference.timing, reference.rr_ref_s) if reference else ("seconds", 1.0)
        return self.controller_class(strategy, shape, ctx.period, options.horizon, measurements,
                                     actuator, timing, rr_ref)

    def summary_lines(self, summary: Mapping[str, Any]) -> list[str]:
        """The MPC's QP time beside the whole tick's (the tick's overhead over its QP)."""
        qp = (summary.get("controller") or {}).get("qp_timing_us") or {}
        tick = summary.get("controller_timing_us") or {}
        if not qp.get("p50"):
            return []
        ratio = f" (the tick takes {tick['p50'] / qp['p50']:.2f}x its QP)" if tick.get("p50") else ""
        return [f"QP solve: p50 {qp['p50']:.1f} us, p99 {qp.get('p99', float('nan')):.1f} us{ratio}"] \
            + _active_line((summary.get("controller") or {}).get("active_ticks"))


class PIDPlugin(TrackingPlugin):
    kind, options_model = "pid", PIDOptions

    def strategy(self, model, options, limits, shape, dt):
        return PIDStrategy(model, dt, options.pid_tau_c, limits.u)


class MPCPlugin(TrackingPlugin):
    kind, options_model = "mpc", MPCOptions

    def strategy(self, model, options, limits, shape, dt):
        return MPCStrategy(model, shape.baseline_mm, options.horizon, limits, options.state_poles,
                           options.solver, options.floor(), shape.trough_mm)


class OffsetFreeMPCPlugin(TrackingPlugin):
    kind, options_model = "offset_free_mpc", OffsetFreeMPCOptions
    controller_class = LearnableTrackingController

    def strategy(self, model, options, limits, shape, dt):
        o = options
        return OffsetFreeStrategy(model, shape.baseline_mm, dt, o.horizon, limits, o.disturbance,
                                  o.observer_poles, o.periodic_memory, o.memory_lag,
                                  o.memory_gain, o.solver, o.memory_on_change, o.floor(),
                                  shape.trough_mm, o.guard_mm, o.memory_index)
