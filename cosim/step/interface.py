"""Interface validation: every channel a scenario and its controller name, checked against
the FMUs' model descriptions before the first step; one-line errors name the variable.

Besides existence and causality this decides, for every value that crosses the bus:
- its type (icpwb.cosim.fmi.types: Integer -> Real allowed, Real -> Integer only with a
  rounding rule, narrowing integers refused, Enumerations by their declared type);
- its unit (icpwb.cosim.fmi.units: converted with factor and offset when both ends define their
  units with the same SI exponents, refused when the exponents differ, matched by name
  only, with a warning, when a unit has no definition);
- the unit each role channel is recorded in (icpwb.cosim.fmi.units.ROLE_UNITS: ICP in mmHg, ...);
- the values of constant inputs (checked against the input's type, never rounded), and
  of signals driving Integer, Boolean and Enumeration inputs (`signal_bus_values`, each
  sample by the same rules, a Boolean from 0 and 1);
- which 64-bit integer values travel exactly (icpwb.cosim.fmi.types.wide): a constant, a
  connection between two 64-bit ports of the same type without a transformation, a
  recorded output; and, for each 64-bit output, the first thing that reads it as a
  float64 (`float_uses`: a measurement, a limit, a connection to a narrower or Real
  input or with a transformation, a converted role channel), where a value beyond 2**53
  is refused;
- the communication step against each FMU's fixed internal step.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from icpwb.cosim.fmi import types as fmi_types
from .bus import CONSTANT, CONTROLLER
from icpwb.cosim.fmi.fmu import FMUError
from icpwb.cosim.plugins import LimitView
from icpwb.cosim.config.signals import Signal
from icpwb.cosim.config.scenario import Scenario, split_channel
from icpwb.cosim.fmi.units import BY_NAME, ROLE_UNITS, UNCHECKED, Conversion, UnitMismatch, known, resolve

ANY = None  # require(): any kind the bus carries


@dataclass(frozen=True)
class InputPrep:
    """What happens to one input's gathered value before it is set."""

    scale: float = 1.0  # y = scale * x + shift: the connection's transformation and unit conversion
    shift: float = 0.0
    round: str | None = None
    range: tuple[float, float] | None = None  # checked after rounding


@dataclass
class Interface:
    driven: dict[str, str]  # input channel -> source channel, CONSTANT or CONTROLLER
    undriven: list[str]  # inputs nothing drives (they keep their start values)
    unchecked_units: list[str]  # connections where an end declares no unit
    limits: dict[str, LimitView]  # limits that watch an output or clamp an actuator
    record: list[str]
    needed: list[str]  # channels the bus must carry
    constants: dict[str, float] = field(default_factory=dict)  # bus value of each constant input
    prep: dict[str, InputPrep] = field(default_factory=dict)  # inputs that need more than a copy
    measurement_conversions: dict[str, Conversion] = field(default_factory=dict)
    measurement_units: dict[str, str] = field(default_factory=dict)  # unit the controller gets
    record_conversions: dict[str, Conversion] = field(default_factory=dict)  # role channels
    record_units: dict[str, str] = field(default_factory=dict)  # unit of each recorded trace
    record_types: dict[str, str] = field(default_factory=dict)  # FMI type of each recorded output
    port_keys: dict[str, str] = field(default_factory=dict)  # channel -> its FMU's getter group
    conversions: list[dict] = field(default_factory=list)  # for the summary and the run file
    warnings: list[str] = field(default_factory=list)  # besides unchecked_units
    signal_vars: dict = field(default_factory=dict)  # non-Real inputs a signal drives: their VarInfo
    wide: dict[str, str] = field(default_factory=dict)  # 64-bit integer channel -> "i8" / "u8"
    exact_constants: dict[str, int] = field(default_factory=dict)  # 64-bit constant inputs
    exact_inputs: set[str] = field(default_factory=set)  # 64-bit inputs copying their source's cell
    float_uses: dict[str, str] = field(default_factory=dict)  # 64-bit output -> what reads it as a float


def signal_bus_values(channel: str, var, samples: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The bus values of a signal driving non-Real input `var`: each sample checked with
    the rules of a constant input (fmi_types.check_value: whole numbers in the type's
    range for an Integer, an item's value for an Enumeration; 0 or 1 for a Boolean),
    never rounded. A sample that does not fit is refused in one line naming it."""
    k = fmi_types.kind(var.type)
    values, first = np.unique(samples, return_index=True)
    for x, i in zip(values.tolist(), first.tolist()):
        value = (x == 1.0) if k == fmi_types.BOOLEAN and x in (0.0, 1.0) else x
        checked = fmi_types.check_value(var, value)
        if isinstance(checked, str):
            if k == fmi_types.BOOLEAN:
                hint = " (a signal drives a Boolean with 0 and 1)"
            elif not float(x).is_integer():
                hint = " (a table with interpolation: hold keeps its values)"
            else:
                hint = ""
            raise FMUError(f"plant.inputs.{channel}: the signal is {x!r} at t={t[i]:.9g} s, but "
                           f"{var.name} is {var.type}: {checked}{hint}")
    return samples


def _unit(units: dict, channel: str, who: str):
    f, v = split_channel(channel)
    if f not in units:
        raise FMUError(f"{who} {channel}: no FMU named '{f}'")
    return units[f], v


@contextmanager
def _at(where: str):
    """FMUErrors raised inside name the scenario field they come from."""
    try:
        yield
    except FMUError as exc:
        raise FMUError(f"{where}: {exc}") from None


def _conv_entry(where: str, frm: str, to: str, c: Conversion) -> dict:
    return {"where": where, "from": frm, "to": to, "from_unit": c.src, "to_unit": c.dst,
            "factor": c.factor, "offset": c.offset, "formula": c.describe()}


def check_interface(units: dict, sc: Scenario, actuators: list[str], measurements: list[str],
                    measurement_units: dict[str, str], partial: bool = False) -> Interface:
    """Check the scenario against `units` (FMU instances, or descriptions alone).

    `partial`: the controller is not built yet (the check before a run): only the
    channels the scenario names for it are known, so a recorded input is taken as one
    it may drive."""
    plant = sc.plant
    h = plant.communication_step
    conversions: list[dict] = []
    warnings: list[str] = []
    for u in units.values():
        for pname, value in plant.fmus[u.name].parameters.items():
            with _at(f"plant.fmus.{u.name}.parameters.{pname}"):
                var = u.require(pname, {"parameter", "input", "structuralParameter"},
                                type_=u.var(pname).type)
            checked = fmi_types.check_value(var, value)
            if isinstance(checked, str):  # refused before anything runs (set_start checks again)
                raise FMUError(f"{u.name} ({u.path.name}): parameter '{pname}' = {value!r}: {checked}")
        fixed = getattr(u, "fixed_step", None)
        if fixed:
            ratio = h / fixed
            if abs(ratio - round(ratio)) > 1e-9 * max(ratio, 1.0) or round(ratio) < 1:
                raise FMUError(f"{u.name} ({u.path.name}): plant.communication_step {h} s is not a "
                               f"whole multiple of the FMU's fixed internal step {fixed} s")
    for role, ch in sc.roles.items():
        u, v = _unit(units, ch, f"roles.{role}")
        with _at(f"roles.{role}"):
            u.var(v)
    driven: dict[str, str] = {}
    unchecked: list[str] = []
    prep: dict[str, InputPrep] = {}
    for link in plant.link_specs:
        a, av = split_channel(link.src)
        b, bv = split_channel(link.dst)
        with _at(f"plant.connections: {link.text}"):
            src = units[a].require(av, {"output"}, type_=ANY)
            dst = units[b].require(bv, {"input"}, type_=ANY)
        why = fmi_types.connection_rule(src, dst, link.round)
        if why:
            raise FMUError(f"{units[b].where(bv)}: {link.text}: {why}")
        what = f"{b} ({units[b].path.name}): variable '{bv}' has unit '{dst.unit or ''}', but " \
               f"{a}.{av} delivers '{src.unit or ''}'"
        if not link.convert_units:
            conv, note = None, None
            warnings.append(f"unit conversion suppressed by the connection: {link.text}")
        else:
            try:
                conv, note = resolve(units[a].unit_def(av), units[b].unit_def(bv), link.text)
            except UnitMismatch as exc:
                raise FMUError(f"{what} ({str(exc).split(': ', 1)[1]})") from None
        if note == UNCHECKED:
            unchecked.append(link.text)
        elif note == BY_NAME:
            warnings.append(f"units match by name only ('{src.unit}' has no BaseUnit definition): "
                            f"{link.text}")
        scale, shift = link.factor, link.offset
        if conv is not None:
            scale, shift = scale * conv.factor, shift * conv.factor + conv.offset
            conversions.append(_conv_entry("connection", link.src, link.dst, conv))
        rng = fmi_types.float_range(dst) if link.round else None
        if (scale, shift) != (1.0, 0.0) or link.round:
            prep[link.dst] = InputPrep(scale, shift, link.round, rng)
        driven[link.dst] = link.src
    constants: dict[str, float] = {}
    exact_constants: dict[str, int] = {}
    signal_vars: dict = {}
    for ch, value in plant.inputs.items():
        u, v = _unit(units, ch, "plant.inputs")
        if isinstance(value, Signal):  # sampled by the master (typed by signal_bus_values)
            with _at(f"plant.inputs.{ch}"):
                var = u.require(v, {"input"}, type_=ANY)
            if fmi_types.kind(var.type) != fmi_types.REAL:
                signal_vars[ch] = var
            constants[ch] = 0.0
            driven[ch] = CONSTANT
            continue
        with _at(f"plant.inputs.{ch}"):
            var = u.require(v, {"input"}, type_=ANY)
        checked = fmi_types.check_value(var, value)
        if isinstance(checked, str):
            raise FMUError(f"plant.inputs.{ch} = {value!r}: {u.where(v)} is {var.type}: {checked}")
        if fmi_types.wide(var):  # exact in its xbus cell; its float slot is read by nothing
            exact_constants[ch] = int(checked[1])
        constants[ch] = float(checked[1])
        driven[ch] = CONSTANT
    for ch in actuators:
        u, v = _unit(units, ch, "controller actuator")
        with _at("controller actuator"):
            var = u.require(v, {"input"}, type_=ANY)
        if var.kind != fmi_types.REAL:
            raise FMUError(f"controller actuator {ch}: {u.where(v)} is {var.type}; controllers "
                           f"command Real inputs")
        if ch in driven:
            raise FMUError(f"controller actuator {ch} is already driven by {driven[ch]}")
        driven[ch] = CONTROLLER
    undriven = [f"{u.name}.{v.name}" for u in units.values() for v in u.variables.values()
                if v.causality == "input" and f"{u.name}.{v.name}" not in driven]
    meas_conv: dict[str, Conversion] = {}
    meas_units: dict[str, str] = {}
    for ch in measurements:
        u, v = _unit(units, ch, "controller measurement")
        with _at("controller measurement"):
            var = u.require(v, {"output"}, type_=ANY)
        want = measurement_units.get(ch)
        meas_units[ch] = var.unit or ""
        if want and var.unit and want != var.unit:
            try:
                conv, _ = resolve(u.unit_def(v), known(want), ch)
            except UnitMismatch as exc:
                raise FMUError(f"the controller expects {ch} in '{want}', but {u.name} "
                               f"({u.path.name}) declares '{var.unit}' "
                               f"({str(exc).split(': ', 1)[1]})") from None
            meas_units[ch] = want
            if conv is not None:
                meas_conv[ch] = conv
                conversions.append(_conv_entry("measurement", ch, "controller", conv))
        elif want and not var.unit:
            warnings.append(f"units not checked (the FMU declares none): the controller expects "
                            f"{ch} in '{want}'")
    for ch in plant.noise:
        u, v = _unit(units, ch, "plant.noise")
        with _at(f"plant.noise.{ch}"):
            u.require(v, {"output"}, type_=ANY)
    limits: dict[str, LimitView] = {}
    for key, lim in sc.limits.items():
        u, v = _unit(units, lim.channel, f"plant.limits.{key}")
        if lim.channel not in actuators:
            with _at(f"plant.limits.{key}"):
                if u.var(v).causality == "input":
                    continue  # an input no controller drives: nothing to enforce
                u.require(v, {"output"}, type_=ANY)
        limits[key] = lim
    record = plant.record
    if record is None:  # every output of every type the bus carries
        record = []
        for u in units.values():
            for var in u.variables.values():
                if var.causality != "output":
                    continue
                why = fmi_types.on_bus(var)
                if why:
                    warnings.append(f"not recorded: {u.name}.{var.name} ({why})")
                else:
                    record.append(f"{u.name}.{var.name}")
        record += list(actuators)
    else:  # the channels of roles are always recorded: metrics and reports need them
        record = list(record) + [ch for ch in sc.roles.values() if ch not in record and
                                 (ch in actuators or _is_output(units, ch))]
    rec_conv: dict[str, Conversion] = {}
    rec_units: dict[str, str] = {}
    rec_types: dict[str, str] = {}
    role_of = {ch: role for role, ch in sc.roles.items()}
    for ch in record:
        u, v = _unit(units, ch, "plant.record")
        with _at("plant.record"):
            acting = ch in actuators or (partial and u.var(v).causality == "input")
            var = u.var(v) if acting else u.require(v, {"output"}, type_=ANY)
        rec_units[ch] = var.unit or ""
        rec_types[ch] = var.type
        role = role_of.get(ch)
        want = ROLE_UNITS.get(role) if role else None
        if want and var.unit and var.unit != want and not acting:
            try:
                conv, note = resolve(u.unit_def(v), known(want), f"roles.{role}: {ch}")
            except UnitMismatch as exc:
                raise FMUError(f"roles.{role}: {ch} has unit '{var.unit}', which cannot be reported "
                               f"in the role's unit '{want}' ({str(exc).split(': ', 1)[1]})") from None
            rec_units[ch] = want
            if conv is not None:
                rec_conv[ch] = conv
                conversions.append(_conv_entry("record", ch, f"role {role}", conv))
    needed = ([k.src for k in plant.link_specs] + record + list(measurements)
              + [lim.channel for lim in limits.values()])
    wide, exact_inputs, float_uses = _exact_paths(units, sc, set(needed) | set(driven), prep,
                                                  exact_constants, measurements, limits, actuators,
                                                  rec_conv, role_of)
    keys = {}
    for ch in set(needed) | set(driven):
        if ch in actuators:
            continue
        u, v = _unit(units, ch, "channel")
        keys[ch] = u.port_key(u.var(v))
    return Interface(driven, undriven, unchecked, limits, record, needed, constants, prep,
                     meas_conv, meas_units, rec_conv, rec_units, rec_types, keys, conversions,
                     warnings, signal_vars, wide, exact_constants, exact_inputs, float_uses)


def _exact_paths(units: dict, sc: Scenario, channels: set[str], prep: dict, exact_constants: dict,
                 measurements: list[str], limits: dict, actuators: list[str], rec_conv: dict,
                 role_of: dict):
    """The 64-bit integer channels (-> their dtype), the 64-bit inputs that copy their
    source's exact cell, and for each 64-bit output the first use that reads it as a
    float64 (where a value beyond 2**53 is refused)."""
    wide: dict[str, str] = {}
    for ch in channels:
        if ch not in actuators:
            f, v = split_channel(ch)
            w = fmi_types.wide(units[f].var(v))
            if w:
                wide[ch] = w
    dtype = wide.get

    exact_inputs = {ch for ch in exact_constants if dtype(ch)}
    uses: dict[str, str] = {}
    for link in sc.plant.link_specs:
        src = dtype(link.src)
        if src is None:
            continue
        if link.dst in prep:
            p = prep[link.dst]
            uses.setdefault(link.src, f"the connection {link.text} (x {p.scale:g} + {p.shift:g})")
        elif src == dtype(link.dst):
            exact_inputs.add(link.dst)
        else:
            f, v = split_channel(link.dst)
            uses.setdefault(link.src, f"the connection {link.text} ({units[f].var(v).type} input)")
    for ch in measurements:
        if dtype(ch):
            uses.setdefault(ch, f"the controller measurement {ch}")
    for key, lim in limits.items():
        if lim.channel not in actuators and dtype(lim.channel):
            uses.setdefault(lim.channel, f"plant.limits.{key}")
    for ch in rec_conv:
        if dtype(ch):
            uses.setdefault(ch, f"roles.{role_of.get(ch, '?')} (recorded converted)")
    return wide, exact_inputs, uses


def _is_output(units: dict, channel: str) -> bool:
    f, v = split_channel(channel)
    var = units[f].variables.get(v)
    return var is not None and var.causality == "output" and fmi_types.on_bus(var) is None
