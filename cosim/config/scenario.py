"""Scenario YAML -> validated, typed objects (pydantic). Nothing downstream reads YAML.

Every error is a ScenarioError whose one-line message starts with the file and the YAML
path of the offending field, e.g. ``tracking.yaml: plant.fmus.Phantom.path: ...``.
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
from pathlib import Path
from typing import Annotated, Any, Union

from dataclasses import dataclass

import yaml
from typing import Literal

from pydantic import (AfterValidator, ConfigDict, Discriminator, Field, StrictBool, Tag,
                      StrictInt, StrictStr, ValidationError, field_validator, model_validator)

from icpwb.cosim import plugins
from icpwb.errors import did_you_mean
from .names import BUILTIN, ScenarioError, split_channel  # noqa: F401 (re-exported)
from icpwb.cosim.plugins import LimitView, PluginError, Roles, RunContext
from .signals import Signal

MIN_STEP_S = 1e-6  # plant.communication_step: below this no FMU or controller is meaningful
MAX_STEPS = 100_000_000  # communication steps of one run (input signals are sampled on them)
MAX_SWEEP_POINTS = 10_000  # runs of one batch
from icpwb.cosim.values import Count, Finite, Number, Strict  # noqa: F401 (plug-ins import them from here)

_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
_CHANNEL = re.compile(rf"^{_IDENT}\.[A-Za-z_][A-Za-z0-9_.\[\]]*$")
_CONNECTION = re.compile(r"^\s*(\S+)\s*->\s*(\S+)\s*$")


def _channel(value: str) -> str:
    if not isinstance(value, str) or not _CHANNEL.match(value):
        raise ValueError(f"'{value}' is not of the form <fmu>.<variable>")
    return value


# Strict types: the FMU's declared type decides later (2.7 is no Integer, true no Real).
Value = StrictBool | StrictInt | Finite | StrictStr
# An input is a constant or a signal, told apart by shape, so that a wrong signal gets
# the signal's own error, not the union's first alternative ("... should be a valid boolean").
InputValue = Annotated[Union[Annotated[Value, Tag("constant")], Annotated[Signal, Tag("signal")]],
                       Discriminator(lambda v: "signal" if isinstance(v, dict) else "constant")]


class SolverSpec(Strict):
    """How the master integrates a Model Exchange FMU (icpwb.cosim.fmi.me)."""

    method: Literal["cvode", "euler", "rk4"] = "cvode"
    rtol: Number = Field(1e-6, gt=0.0, lt=1.0)
    atol: Number | None = Field(None, gt=0.0, description="default: rtol x each state's nominal")
    max_step: Number | None = Field(None, gt=0.0, description="cvode: largest internal step [s]")
    step: Number | None = Field(None, gt=0.0, description="euler, rk4: sub-step [s] (default: "
                                                             "the communication step)")
    max_num_steps: Count = Field(100000, ge=1, description="cvode: internal steps allowed in one "
                                                           "communication step")

    @model_validator(mode="after")
    def _fits_method(self):
        if self.method == "cvode" and self.step is not None:
            raise ValueError("step applies to the fixed-step methods (euler, rk4); cvode takes "
                             "max_step")
        if self.method != "cvode" and (self.max_step is not None or self.atol is not None):
            raise ValueError(f"max_step and atol apply to cvode; {self.method} takes step")
        return self


class FMUSpec(Strict):
    path: str = Field(description="FMU file, relative to the scenario file, or builtin:<Model>")
    parameters: dict[str, Value] = Field(default_factory=dict)
    interface: Literal["auto", "cs", "me"] = Field(
        "auto", description="cs: Co-Simulation, me: Model Exchange integrated by the master, "
                            "auto: Co-Simulation when the FMU offers it")
    solver: SolverSpec | None = Field(None, description="Model Exchange only")


class ConnectionSpec(Strict):
    """A connection written as a mapping: `{from: A.x, to: B.y, round: nearest}`; the value
    becomes factor * x + offset (in the source's unit) before any unit conversion."""

    from_: str = Field(alias="from")
    to: str
    round: Literal["nearest", "floor", "ceil", "truncate"] | None = Field(
        None, description="how a Real output feeds an Integer input")
    factor: Finite = 1.0
    offset: Finite = 0.0
    convert_units: StrictBool = Field(True, description="false: no unit conversion (SSP's "
                                                         "suppressUnitConversion)")

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @field_validator("from_", "to")
    @classmethod
    def _ends(cls, v: str) -> str:
        return _channel(v)

    def text(self) -> str:
        return f"{self.from_} -> {self.to}"


@dataclass(frozen=True)
class Link:
    """One connection, whichever way it was written."""

    src: str
    dst: str
    round: str | None = None
    factor: float = 1.0
    offset: float = 0.0
    convert_units: bool = True

    @property
    def text(self) -> str:
        return f"{self.src} -> {self.dst}"


class Limit(Strict):
    channel: str | None = Field(None, description="default: the role of the limit's name")
    min: Finite | None = None
    max: Finite | None = None

    @field_validator("channel")
    @classmethod
    def _check_channel(cls, v: str | None) -> str | None:
        return v if v is None else _channel(v)

    @model_validator(mode="after")
    def _ordered(self):
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"min {self.min} is above max {self.max}")
        return self


# Default limits attach to roles and apply only where the scenario binds the role
# (`limits: {position: null}` removes one): the paper's box constraints and a safe ICP.
DEFAULT_LIMITS = {
    "position": Limit(min=0.0, max=2.6),
    "velocity": Limit(min=-100.0, max=100.0),
    "current": Limit(min=-10.0, max=10.0),
    "icp": Limit(min=0.0, max=40.0),
}


class PlantSpec(Strict):
    ssp: str | None = Field(None, description="an .ssp file (relative to the scenario) giving the "
                                              "FMUs, connections and parameters; fmus and "
                                              "connections given here are merged over it")
    fmus: dict[str, FMUSpec] = Field(min_length=1, description="stepped in this order")
    connections: list[str | ConnectionSpec] = Field(default_factory=list)
    # checked against the duration and each FMU's capabilities (Scenario, icpwb.cosim.step.interface)
    communication_step: Number = Field(0.001, ge=MIN_STEP_S, le=60.0)
    inputs: dict[str, InputValue] = Field(default_factory=dict, description="constant inputs "
                                             "or signals (icpwb.cosim.config.signals), "
                                     "in the FMU's unit and type")
    noise: dict[str, Finite] = Field(default_factory=dict, description="measurement noise std")
    limits: dict[str, Limit | None] = Field(default_factory=dict,
                                            description="added to / overriding the role defaults")
    record: list[str] | None = None
    watchdog_s: Number = Field(60.0, gt=0.0, description="wall seconds an FMU call or "
                               "controller tick may take before the run is ended")
    master: Literal["auto", "compiled", "python"] | None = Field(
        None, description="stepping loop (icpwb.cosim.step.ckernel); default: $ICPWB_MASTER, else auto")
    pacing: Literal["none", "realtime"] = Field(
        "none", description="realtime: each controller tick waits for its wall-clock deadline "
                            "(icpwb.cosim.step.pacing); none: as fast as the machine runs")
    max_lateness_ms: Number | None = Field(
        None, gt=0.0, description="realtime pacing: a tick starting this many ms after its "
                                  "deadline fails the run (default: no limit)")

    @field_validator("fmus")
    @classmethod
    def _fmu_names(cls, v: dict) -> dict:
        for name in v:
            if not re.fullmatch(_IDENT, name):
                raise ValueError(f"FMU name '{name}' must be an identifier (letters, digits, _)")
        return v

    @field_validator("connections")
    @classmethod
    def _connections(cls, v: list) -> list:
        for c in v:
            if isinstance(c, ConnectionSpec):
                continue
            m = _CONNECTION.match(c) if isinstance(c, str) else None
            if not m:
                raise ValueError(f"connection '{c}' is not of the form 'A.out -> B.in'")
            _channel(m.group(1)), _channel(m.group(2))
        return v

    @field_validator("inputs", "noise")
    @classmethod
    def _keys_are_channels(cls, v: dict) -> dict:
        for k in v:
            _channel(k)
        return v

    @field_validator("noise")
    @classmethod
    def _std_non_negative(cls, v: dict[str, float]) -> dict[str, float]:
        for k, s in v.items():
            if not s >= 0.0:
                raise ValueError(f"noise std of {k} must be >= 0, got {s}")
        return v

    @field_validator("record")
    @classmethod
    def _record(cls, v):
        for k in v or []:
            _channel(k)
        return v

    @property
    def link_specs(self) -> list[Link]:
        out = []
        for c in self.connections:
            if isinstance(c, ConnectionSpec):
                out.append(Link(c.from_, c.to, c.round, c.factor, c.offset, c.convert_units))
            else:
                out.append(Link(*_CONNECTION.match(c).groups()))
        return out

    @property
    def links(self) -> list[tuple[str, str, str, str]]:
        return [(*split_channel(k.src), *split_channel(k.dst)) for k in self.link_specs]

    @model_validator(mode="after")
    def _wiring(self):
        names = set(self.fmus)
        targets: dict[str, str] = {}
        for link in self.link_specs:
            src, dst, c = link.src, link.dst, link.text
            for end in (src, dst):
                if split_channel(end)[0] not in names:
                    raise ValueError(f"connection '{c}': no FMU named '{split_channel(end)[0]}'")
            if dst in targets:
                raise ValueError(f"input {dst} is connected twice ({targets[dst]} and {src})")
            targets[dst] = src
        for k in self.inputs:
            if split_channel(k)[0] not in names:
                raise ValueError(f"inputs: no FMU named '{split_channel(k)[0]}'")
            if k in targets:
                raise ValueError(f"inputs: {k} is also connected to {targets[k]}")
        return self


class TimingSpec(Strict):
    """A real-time target's timing in the controller call path (icpwb.cosim.step.timing);
    the defaults are the ideal target: each command applied at its own tick, no jitter."""

    delay_ticks: Literal[0, 1] = Field(0, description="1: the command computed from y_k is "
                                       "applied at tick k+1 (one tick of computation delay)")
    jitter_s: Number = Field(0.0, ge=0.0, description="each tick samples and commands late by a "
                             "seeded uniform 0..jitter_s, in whole communication steps; the "
                             "controller is told the nominal tick time")


class ControllerSpec(Strict):
    type: str = Field("none", description="none, python, or a name in the icpwb.controllers registry")
    period: Number = Field(0.01, gt=0.0, le=1.0)
    class_: str | None = Field(None, alias="class", description="module:Class for type python; "
                               "the module is imported (a scenario is as trusted as a script)")
    actuator: str | None = Field(None, description="default: the plug-in's choice (a role)")
    measurements: list[str] | None = Field(None, description="default: the plug-in's choice")
    options: dict[str, Any] = Field(default_factory=dict)
    timing: TimingSpec = Field(default_factory=TimingSpec)

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @field_validator("actuator")
    @classmethod
    def _act(cls, v):
        return v if v is None else _channel(v)

    @field_validator("measurements")
    @classmethod
    def _meas(cls, v):
        for k in v or []:
            _channel(k)
        return v

    @model_validator(mode="after")
    def _python_needs_class(self):
        if self.type == "python" and not self.class_:
            raise ValueError("type 'python' needs 'class: module:Class'")
        if self.class_ and not re.match(r"^[\w.]+:\w+$", self.class_):
            raise ValueError(f"class '{self.class_}' is not of the form module:Class")
        return self


class OutputSpec(Strict):
    dir: str = "runs"
    flush_every: Number = Field(1.0, gt=0.0, le=1.0, description="simulated seconds")
    record_every: Count = Field(1, ge=1, description="record every n-th communication step")
    compress: StrictBool = Field(False, description="shuffle + deflate the streams (about 0.7x "
                                 "the size; 160 ns per sample written, see docs/run-file.md)")


def _check_jitter(jitter: float, h: float, period: float) -> None:
    """A tick moves by whole communication steps and stays before the next tick."""
    if jitter == 0.0:
        return
    steps = jitter / h
    if abs(steps - round(steps)) > 1e-9 * steps or round(steps) < 1:
        raise ValueError(f"controller.timing.jitter_s {jitter} s is not a whole multiple of "
                         f"plant.communication_step {h} s (a tick moves by whole steps)")
    if jitter >= period - 0.5 * h:
        raise ValueError(f"controller.timing.jitter_s {jitter} s is not below "
                         f"controller.period {period} s (a tick would reach the next one)")


def _run_name(v: str) -> str:
    if v.strip(".") == "":
        raise ValueError(f"name '{v}' is not a usable folder name")
    return v


class Scenario(Strict):
    name: Annotated[str, AfterValidator(_run_name)] = Field(pattern=r"^[A-Za-z0-9_.=-]{1,80}$")
    duration: Number = Field(gt=0.0, le=86400.0)
    seed: Count = Field(0, ge=0, lt=2**63)
    roles: dict[str, str] = Field(default_factory=dict, description="meaning -> <fmu>.<variable>")
    plant: PlantSpec
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    reference: dict[str, Any] | None = Field(None, description="the controller plug-in's section")
    learning: dict[str, Any] | None = Field(None, description="the learner plug-in's section")
    link: str | None = Field(None, description="udp://HOST:PORT or serial:///dev/X: the learning "
                             "section runs here, the controller on the target at the link's far "
                             "end (icpwb bench serve; docs/link.md)")
    output: OutputSpec = Field(default_factory=OutputSpec)
    sweep: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(
        default_factory=dict, description="dotted key -> values, one run per point of the grid; "
        "a value may be {value: X, label: NAME}, NAME then names the point's run")

    @field_validator("sweep")
    @classmethod
    def _sweep_points(cls, v: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in v.items():
            for i, value in enumerate(values):
                try:
                    sweep_value(value)
                except ValueError as exc:
                    raise ValueError(f"{key}[{i}]: {exc}") from None
        return v

    @field_validator("roles")
    @classmethod
    def _roles(cls, v: dict[str, str]) -> dict[str, str]:
        for role, ch in v.items():
            if not re.fullmatch(_IDENT, role):
                raise ValueError(f"role '{role}' must be an identifier")
            try:
                _channel(ch)
            except ValueError as exc:
                raise ValueError(f"{role}: {exc}") from None
        return v

    @model_validator(mode="after")
    def _consistent(self):
        h = self.plant.communication_step
        ratio = self.controller.period / h
        # without a controller an unstated period does not constrain the step
        ticking = self.controller.type != "none" or "period" in self.controller.model_fields_set
        if ticking and (abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1):
            raise ValueError(f"controller.period {self.controller.period} s is not a whole "
                             f"multiple of plant.communication_step {h} s")
        _check_jitter(self.controller.timing.jitter_s, h, self.controller.period)
        if self.duration < h:
            raise ValueError(f"duration {self.duration} s is shorter than one communication step")
        steps = self.duration / h
        if steps > MAX_STEPS:
            raise ValueError(f"duration {self.duration} s at plant.communication_step {h} s is "
                             f"{steps:.3g} steps; a run takes at most {MAX_STEPS:.0e}")
        if abs(steps - round(steps)) > 1e-9 * steps:
            raise ValueError(f"duration {self.duration} s is not a whole multiple of "
                             f"plant.communication_step {h} s ({steps:.6g} steps)")
        fmus = self.plant.fmus
        for role, ch in self.roles.items():
            if split_channel(ch)[0] not in fmus:
                raise ValueError(f"roles.{role}: no FMU named '{split_channel(ch)[0]}'")
        named = ([("controller.actuator", self.controller.actuator)] +
                 [("controller.measurements", m) for m in self.controller.measurements or []])
        for where, ch in named:
            if ch is not None and split_channel(ch)[0] not in fmus:
                raise ValueError(f"{where}: no FMU named '{split_channel(ch)[0]}'")
        for name, lim in self.plant.limits.items():
            if lim is None:
                continue
            ch = lim.channel or self.roles.get(name)
            if ch is None:
                raise ValueError(f"plant.limits.{name}: no channel, and no role '{name}' to "
                                 f"take it from")
            if split_channel(ch)[0] not in fmus:
                raise ValueError(f"plant.limits.{name}: no FMU named '{split_channel(ch)[0]}'")
        return self

    @property
    def limits(self) -> dict[str, LimitView]:
        """Role defaults where the role is bound, overridden or removed by plant.limits."""
        out: dict[str, LimitView] = {}
        merged: dict[str, Limit | None] = {r: lim for r, lim in DEFAULT_LIMITS.items()
                                           if r in self.roles}
        merged |= self.plant.limits
        for name, lim in merged.items():
            if lim is not None:
                out[name] = LimitView(lim.channel or self.roles[name], lim.min, lim.max)
        return out


# ------------------------------------------------------------------------------------
def _one_line(text: str) -> str:
    """Errors are one line: control characters from user keys and values are escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _loc(loc: tuple) -> str:
    return ".".join(_one_line(str(p)) for p in loc)


def _explain(err: ValidationError, source: str, prefix: tuple = ()) -> ScenarioError:
    errs = err.errors()
    first = errs[0]
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    loc = prefix + tuple(first["loc"])
    if loc[:2] == ("plant", "inputs") and len(loc) > 3 and loc[3] in ("signal", "constant"):
        loc = loc[:3] + tuple(p for p in loc[4:] if p != "points")  # the union's tags, steps' list
    where = f"{_loc(loc)}: " if loc else ""
    return ScenarioError(f"{source}: {where}{_one_line(msg)}{more}")


class Sections:
    """The plug-ins a scenario names and their sections, validated by the plug-ins' models."""

    def __init__(self, controller=None, options=None, reference=None, learner=None,
                 learning=None):
        self.controller, self.options, self.reference = controller, options, reference
        self.learner, self.learning = learner, learning


def _section(model, data: dict, prefix: tuple, source: str):
    if model is None:
        if data:
            raise ScenarioError(f"{source}: {_loc(prefix)}: this plug-in takes no options")
        return None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise _explain(exc, source, prefix) from None
    except Exception as exc:  # a plug-in's validator that raised something else
        raise ScenarioError(f"{source}: {_loc(prefix)}: the plug-in's validation raised "
                            f"{type(exc).__name__}: {_one_line(str(exc))}") from None


def _plugin(group: str, name: Any, where: str, source: str):
    if not isinstance(name, str):
        raise ScenarioError(f"{source}: {where}: a plug-in name is expected, got {name!r}")
    try:
        return plugins.load(group, name)
    except PluginError as exc:
        raise ScenarioError(f"{source}: {where}: {_one_line(str(exc))}") from None


def _checked(check, source: str, *args) -> None:
    """A plug-in's cross-check; its ValueError names the field (e.g. reference.magnitude_mm)."""
    try:
        check(*args)
    except (ValueError, PluginError) as exc:
        raise ScenarioError(f"{source}: {_one_line(str(exc).splitlines()[0])}") from None
    except Exception as exc:  # an untrusted plug-in's bug is still a one-line refusal
        raise ScenarioError(f"{source}: the plug-in's check raised {type(exc).__name__}: "
                            f"{_one_line(str(exc).splitlines()[0] if str(exc) else '')}") from None


def _python_controller(spec: str, source: str) -> None:
    """Refuse `type: python` under ICPWB_NO_PYTHON, else check the class it names (its
    module is imported: a scenario is as trusted as a script)."""
    try:
        if not plugins.python_allowed():
            raise PluginError(f"controller.type: python would import '{spec}' and is refused "
                              f"({plugins.NO_PYTHON}=1, icpwb run --no-python)")
        plugins.python_class(spec, "controller")
    except PluginError as exc:
        raise ScenarioError(f"{source}: {_one_line(str(exc))}") from None


def _linked(sc: Scenario, source: str) -> None:
    """A scenario that names a link learns here and controls at the far end."""
    if sc.learning is None:
        raise ScenarioError(f"{source}: link: only a learning scenario runs over a link")
    if sc.controller.type != "none":
        raise ScenarioError(f"{source}: link: the controller runs on the target (its own "
                            f"scenario); leave the controller section out here")


def _validate_plugins(sc: Scenario, ctx: RunContext, source: str) -> Sections:
    kind = sc.controller.type
    out = Sections()
    if kind in ("none", "python"):
        if sc.reference is not None:
            raise ScenarioError(f"{source}: reference: a '{kind}' controller takes no reference "
                                f"section")
        if kind == "python":
            _python_controller(sc.controller.class_, source)
    else:
        plugin = _plugin(plugins.CONTROLLERS, kind, "controller.type", source)
        out.controller = plugin
        out.options = _section(plugin.options_model, sc.controller.options,
                               ("controller", "options"), source)
        if plugin.reference_model is None and sc.reference is not None:
            raise ScenarioError(f"{source}: reference: the '{kind}' controller takes no "
                                f"reference section")
        out.reference = _section(plugin.reference_model, sc.reference or {}, ("reference",),
                                 source) if plugin.reference_model is not None else None
        _checked(plugin.check, source, out.options, out.reference, ctx)
    if sc.link is not None:
        _linked(sc, source)
    if sc.learning is not None:
        if sc.link is None and (out.controller is None or not plugins.supports_learning(out.controller)):
            raise ScenarioError(f"{source}: learning: the '{kind}' controller cannot be driven "
                                f"by a learner (use one that supports learning, e.g. "
                                f"offset_free_mpc)")
        section = dict(sc.learning)
        name = section.pop("learner", "gp_ucb")
        out.learner = _plugin(plugins.LEARNERS, name, "learning.learner", source)
        out.learning = _section(out.learner.options_model, section, ("learning",), source)
        _checked(out.learner.check, source, out.learning, ctx)
    return out


def parse_scenario(data: Any, source: str = "scenario", base_dir: Path | None = None) -> "Loaded":
    """Validate one scenario mapping, plug-in sections included (sweeps not yet expanded)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: the scenario must be a mapping of keys, got {type(data).__name__}")
    checked = data
    if isinstance(data.get("plant"), dict) and data["plant"].get("ssp") is not None:
        from .ssp import SSPError, expand_plant  # the plant comes from an SSP file

        try:
            checked = dict(data, plant=expand_plant(data["plant"], base_dir or Path.cwd()))
        except SSPError as exc:
            raise ScenarioError(f"{source}: plant.ssp: {_one_line(str(exc))}") from None
        except Exception as exc:  # a malformed plant around the ssp key: still one line
            raise ScenarioError(f"{source}: plant.ssp: {type(exc).__name__}: "
                                f"{_one_line(str(exc).splitlines()[0] if str(exc) else '')}") from None
    try:
        scenario = Scenario.model_validate(checked)
    except ValidationError as exc:
        raise _explain(exc, source) from None
    loaded = Loaded(scenario, data, source, base_dir or Path.cwd())
    loaded.sections = _validate_plugins(scenario, loaded.context(), source)
    return loaded


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML keeps the last of duplicated keys silently; a scenario must not."""


def _mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            continue  # let the constructor report it
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicated key '{key}'", key_node.start_mark)
        seen.add(key)
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)
# YAML 1.2 floats: PyYAML (YAML 1.1) reads an unquoted 1e-3 as text; a scenario means a number.
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def load_scenario_text(text: str, source: str = "scenario", base_dir: Path | None = None) -> "Loaded":
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark else source
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ScenarioError(f"{where}: YAML syntax error: {_one_line(problem)}") from None
    return parse_scenario(data, source, base_dir)


def load_scenario(path: Path | str) -> "Loaded":
    """The scenario in file `path`; a relative path that names no file here may name a
    shipped scenario (`tracking_pid`, `bench/tracking_pid.yaml`), so they run from any
    folder, installed or in a checkout."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError as exc:
        shipped = None if path.is_absolute() else shipped_scenario(path)
        if shipped is None:
            names = [p.relative_to(SCENARIO_DIR).with_suffix("").as_posix()
                     for p in sorted(SCENARIO_DIR.rglob("*.yaml"))]
            raise ScenarioError(f"{path}: cannot read the scenario ({exc.strerror}; nor is it a "
                                f"shipped scenario){did_you_mean(path.with_suffix('').as_posix(), names)}") from None
        path, text = shipped, shipped.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read the scenario ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: the scenario is not UTF-8 text") from None
    return load_scenario_text(text, path.name, path.parent.resolve())


def shipped_scenario(name: Path) -> Path | None:
    """The shipped scenario file that relative `name` (with or without .yaml, with or
    without a leading `scenarios/`, as the docs write it) names, if any."""
    names = [name] + ([Path(*name.parts[1:])] if len(name.parts) > 1 and name.parts[0] == "scenarios" else [])
    for candidate in [c for n in names for c in (SCENARIO_DIR / n, SCENARIO_DIR / f"{n}.yaml")]:
        if candidate.suffix == ".yaml" and candidate.is_file():
            return candidate
    return None


class Loaded:
    """A validated scenario with its raw data (for sweeps), its plug-in sections and where
    it came from."""

    def __init__(self, scenario: Scenario, raw: dict, source: str, base_dir: Path):
        self.scenario = scenario
        self.raw = raw
        self.source = source
        self.base_dir = base_dir
        self.sections = Sections()
        self.sweep: dict[str, Any] = {}  # the swept key -> value of an expanded sweep point

    @property
    def text(self) -> str:
        return yaml.safe_dump(self.raw, sort_keys=False)

    @property
    def roles(self) -> Roles:
        return Roles(dict(self.scenario.roles))

    def output_root(self, override: str | Path | None = None) -> Path:
        """The folder that holds this run's folder: `override`, else output.dir against the
        scenario's folder; for a built-in scenario of an installed package, ./runs in the
        working directory (site-packages is no place for run files)."""
        if override:
            return Path(override).resolve()
        if not SCENARIOS_IN_CHECKOUT and self.base_dir.resolve().is_relative_to(SCENARIO_DIR):
            return (Path.cwd() / "runs").resolve()
        return (self.base_dir / self.scenario.output.dir).resolve()

    def context(self, say=None) -> RunContext:
        """What plug-ins are told about this run (`say`: where progress lines go)."""
        sc = self.scenario
        return RunContext(period=sc.controller.period, seed=sc.seed, base_dir=self.base_dir,
                          roles=self.roles, limits=sc.limits, source=self.source,
                          say=say or (lambda text: None))

    def digest(self) -> str:
        """sha256 of the resolved scenario (canonical JSON of its raw mapping)."""
        text = json.dumps(self.raw, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def sweep_points(self) -> int:
        """Points of the sweep grid (1 without a sweep), counted without expanding it."""
        return math.prod(len(v) for v in self.scenario.sweep.values()) if self.scenario.sweep else 1

    def expand(self) -> list[tuple[str, "Loaded"]]:
        """One (run name, scenario) per point of the sweep grid; no sweep: itself.

        `sweep:` maps dotted keys (``plant.fmus.Phantom.parameters.heart_rate``, ``seed``)
        to lists of values; the grid is their product, in the order written. A value is
        either the value itself or ``{value: X, label: NAME}``; the run of a point is named
        ``<name>-<part>-<part>...`` with one part per key: NAME where the value has a
        label, else ``<last part of the key>=<value>`` (an FMU path by its file stem, with
        a short hash of the whole value where two values of the key share a stem). Each
        expanded scenario's `sweep` holds its point (key -> value)."""
        sweep = self.scenario.sweep
        if not sweep:
            return [(self.scenario.name, self)]
        if self.sweep_points > MAX_SWEEP_POINTS:
            raise ScenarioError(f"{self.source}: sweep: {self.sweep_points} points "
                                f"({' x '.join(str(len(v)) for v in sweep.values())}); a batch takes at "
                                f"most {MAX_SWEEP_POINTS}")
        keys = list(sweep)
        parts = {key: _name_parts(key, sweep[key]) for key in keys}
        runs, seen = [], {}
        for idx in itertools.product(*(range(len(sweep[k])) for k in keys)):
            raw = copy.deepcopy(self.raw)
            raw.pop("sweep")
            point = {}
            for key, i in zip(keys, idx):
                point[key] = sweep_value(sweep[key][i])[0]
                _assign(raw, key, copy.deepcopy(point[key]), self.source)
            label = [parts[key][i] for key, i in zip(keys, idx)]
            raw["name"] = _sweep_name(self.scenario.name, label)
            if raw["name"] in seen:
                raise ScenarioError(f"{self.source}: sweep: points ({seen[raw['name']]}) and "
                                    f"({', '.join(label)}) get the same run name '{raw['name']}'")
            seen[raw["name"]] = ", ".join(label)
            run = parse_scenario(raw, f"{self.source} (sweep {', '.join(label)})", self.base_dir)
            run.sweep = point
            runs.append((raw["name"], run))
        return runs


SWEEP_LABEL = re.compile(r"^[A-Za-z0-9_.=-]{1,40}$")


def sweep_value(item: Any) -> tuple[Any, str | None]:
    """(value, label) of one entry of a sweep list: ``{value: X, label: NAME}`` or the
    value itself (label None). NAME: 1-40 of A-Z a-z 0-9 _ . = -, as it names a folder."""
    if not (isinstance(item, dict) and "value" in item and set(item) <= {"value", "label"}):
        return item, None
    label = item.get("label")
    if label is None:
        return item["value"], None
    if not isinstance(label, str) or not SWEEP_LABEL.match(label) or label.strip(".") == "":
        raise ValueError(f"label {label!r} is not a usable run name part (1-40 of A-Z a-z 0-9 _ . = -)")
    return item["value"], label


def _name_parts(key: str, values: list[Any]) -> list[str]:
    """The run-name part of each value of one swept key: its label, or `key=slug`; slugs
    that two different values share get a short hash of the value."""
    pairs = [sweep_value(v) for v in values]
    slugs = [_slug(value) for value, _ in pairs]
    texts = [json.dumps(value, sort_keys=True, default=str) for value, _ in pairs]
    clash = {s for s in slugs if len({t for t, s2 in zip(texts, slugs) if s2 == s}) > 1}
    short = _one_line(key.rsplit(".", 1)[-1])
    out = []
    for (value, label), slug, text in zip(pairs, slugs, texts):
        if label is not None:
            out.append(label)
            continue
        if slug in clash:
            slug = f"{slug}_{hashlib.sha1(text.encode()).hexdigest()[:6]}"
        out.append(f"{short}={slug}")
    return out


def _sweep_name(base: str, label: list[str]) -> str:
    """`base-part-...`, kept within 80 characters by a hash of the full name."""
    name = f"{base}-" + "-".join(label)
    if len(name) <= 80:
        return name
    tag = hashlib.sha1(name.encode()).hexdigest()[:10]
    return f"{name[:69]}-{tag}"


def _slug(value: Any) -> str:
    s = str(value).removeprefix(BUILTIN)
    if "/" in s:  # a path: its file's stem, or the model after '#' (dir/Lib.mo#Model)
        file, _, model = s.partition("#")
        s = model or Path(file).stem
    return re.sub(r"[^A-Za-z0-9_.]", "_", s)[:24]


def _assign(raw: dict, dotted: str, value: Any, source: str) -> None:
    """Set raw[a][b][c] = value for dotted 'a.b.c'; missing mappings are created and the
    result is validated like any scenario, so a wrong path is reported by its name. After
    `parameters`, the rest of the path is one parameter name (it may contain dots), after
    `plant.inputs` and `plant.noise` one channel (`plant.inputs.Balloon.position`)."""
    node = raw
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        if not isinstance(node, dict):
            raise ScenarioError(f"{source}: sweep.{dotted}: '{'.'.join(parts[:i])}' is not a mapping")
        whole_rest = part == "parameters" or (i == 1 and parts[0] == "plant" and part in ("inputs", "noise"))
        if whole_rest and i < len(parts) - 1:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                break
            node[".".join(parts[i + 1:])] = value
            return
        if i == len(parts) - 1:
            node[part] = value
            return
        node = node.setdefault(part, {})
    raise ScenarioError(f"{source}: sweep.{dotted}: '{'.'.join(parts[:i + 1])}' is not a mapping")


# the same expression finds scenarios/ in a checkout (beside cosim/) and in an installed wheel
# (icpwb/scenarios beside icpwb/cosim)
SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"
SCENARIOS_IN_CHECKOUT = (SCENARIO_DIR.parent / "pyproject.toml").is_file()
PLANT_ONLY = SCENARIO_DIR / "plant_only.yaml"
DEFAULT_SCENARIO = SCENARIO_DIR / "modulation_90bpm.yaml"  # the workbench's main job
