"""Interface validation: every channel a scenario and its controller name, checked against
the FMUs' model descriptions before the first step; one-line errors name the variable."""
from __future__ import annotations

from dataclasses import dataclass

from .bus import CONSTANT, CONTROLLER
from .fmu import FMUError, FMUInstance
from .plugins import LimitView
from .scenario import Scenario, split_channel


@dataclass(frozen=True)
class Interface:
    driven: dict[str, str]  # input channel -> source channel, CONSTANT or CONTROLLER
    undriven: list[str]  # inputs nothing drives (they keep their start values)
    unchecked_units: list[str]  # connections where an end declares no unit
    limits: dict[str, LimitView]  # limits that watch an output or clamp an actuator
    record: list[str]
    needed: list[str]  # channels the bus must carry


def _unit(units: dict[str, FMUInstance], channel: str, who: str) -> tuple[FMUInstance, str]:
    f, v = split_channel(channel)
    if f not in units:
        raise FMUError(f"{who} {channel}: no FMU named '{f}'")
    return units[f], v


def check_interface(units: dict[str, FMUInstance], sc: Scenario, actuators: list[str],
                    measurements: list[str], measurement_units: dict[str, str]) -> Interface:
    plant = sc.plant
    for u in units.values():
        for pname in plant.fmus[u.name].parameters:
            u.require(pname, {"parameter", "input"}, type_=u.var(pname).type)
    for role, ch in sc.roles.items():
        u, v = _unit(units, ch, f"roles.{role}")
        u.var(v)
    driven: dict[str, str] = {}
    unchecked: list[str] = []
    for a, av, b, bv in plant.links:
        src = units[a].require(av, {"output"})
        dst = units[b].require(bv, {"input"})
        if not (src.unit and dst.unit):
            unchecked.append(f"{a}.{av} -> {b}.{bv}")
        elif src.unit != dst.unit:
            raise FMUError(f"{b} ({units[b].path.name}): variable '{bv}' has unit '{dst.unit}', "
                           f"but {a}.{av} delivers '{src.unit}'")
        driven[f"{b}.{bv}"] = f"{a}.{av}"
    for ch in plant.inputs:
        u, v = _unit(units, ch, "plant.inputs")
        u.require(v, {"input"})
        driven[ch] = CONSTANT
    for ch in actuators:
        u, v = _unit(units, ch, "controller actuator")
        u.require(v, {"input"})
        if ch in driven:
            raise FMUError(f"controller actuator {ch} is already driven by {driven[ch]}")
        driven[ch] = CONTROLLER
    undriven = [f"{u.name}.{v.name}" for u in units.values() for v in u.variables.values()
                if v.causality == "input" and f"{u.name}.{v.name}" not in driven]
    for ch in measurements:
        u, v = _unit(units, ch, "controller measurement")
        var = u.require(v, {"output"})
        want = measurement_units.get(ch)
        if want and var.unit and want != var.unit:
            raise FMUError(f"the controller expects {ch} in '{want}', but {u.name} "
                           f"({u.path.name}) declares '{var.unit}'")
    for ch in plant.noise:
        u, v = _unit(units, ch, "plant.noise")
        u.require(v, {"output"})
    limits: dict[str, LimitView] = {}
    for key, lim in sc.limits.items():
        u, v = _unit(units, lim.channel, f"plant.limits.{key}")
        if lim.channel not in actuators:
            if u.var(v).causality == "input":
                continue  # an input no controller drives: nothing to enforce
            u.require(v, {"output"})
        limits[key] = lim
    record = plant.record
    if record is None:
        record = [f"{u.name}.{v.name}" for u in units.values() for v in u.variables.values()
                  if v.causality == "output" and v.type == "Real"] + list(actuators)
    else:  # the channels of roles are always recorded: metrics and reports need them
        record = list(record) + [ch for ch in sc.roles.values() if ch not in record and
                                 (ch in actuators or _is_output(units, ch))]
    for ch in record:
        u, v = _unit(units, ch, "plant.record")
        if ch not in actuators:
            u.require(v, {"output"})
    needed = ([f"{a}.{av}" for a, av, _, _ in plant.links] + record + list(measurements)
              + [lim.channel for lim in limits.values()])
    return Interface(driven, undriven, unchecked, limits, record, needed)


def _is_output(units: dict[str, FMUInstance], channel: str) -> bool:
    f, v = split_channel(channel)
    var = units[f].variables.get(v)
    return var is not None and var.causality == "output" and var.type == "Real"
