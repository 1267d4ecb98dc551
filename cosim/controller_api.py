"""The protocol between the master and any controller (PID, MPC, learning loops, yours).

The master calls `reset` once before the first tick and `step` every controller period
with the measured channels in the order the controller asked for. `step` writes its
actuator values into `u` and any traces it wants recorded into `log`; both are
preallocated arrays, so a tick allocates nothing on the master's side.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass
class ControllerContext:
    period: float  # s
    start_time: float
    scenario: Any  # cosim.scenario.Scenario
    base_dir: Any  # folder of the scenario file (for model files)
    seed: int
    extras: dict = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    measurements: list[str]  # plant channels read each tick, "<fmu>.<variable>"
    actuators: list[str]  # plant inputs written each tick
    log_channels: list[tuple[str, str]]  # (name, unit) of extra traces

    def reset(self, ctx: ControllerContext) -> None: ...

    def step(self, t: float, y: np.ndarray, u: np.ndarray, log: np.ndarray) -> None: ...


class ControllerError(RuntimeError):
    """A controller that raised; the run is stopped and marked failed."""


def finish(controller: Controller) -> dict:
    """A controller's own summary block, if it has one (e.g. solver failures)."""
    fn = getattr(controller, "summary", None)
    return fn() if callable(fn) else {}


def load_python_controller(spec: str, options: dict) -> Controller:
    """Instantiate 'module:Class' with the scenario's controller.options."""
    module_name, _, cls_name = spec.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), cls_name)
    except (ImportError, AttributeError) as exc:
        raise ControllerError(f"controller.class: cannot import '{spec}' ({exc})") from None
    try:
        ctrl = cls(**options)
    except TypeError as exc:
        raise ControllerError(f"controller.options do not fit {spec}: {exc}") from None
    for attr in ("measurements", "actuators", "log_channels", "reset", "step"):
        if not hasattr(ctrl, attr):
            raise ControllerError(f"controller {spec} has no '{attr}' (see cosim.controller_api)")
    return ctrl
