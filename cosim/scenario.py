"""Scenario YAML -> validated, typed objects (pydantic). Nothing downstream reads YAML.

Every error is a ScenarioError whose one-line message starts with the file and the YAML
path of the offending field, e.g. ``tracking.yaml: plant.fmus.Phantom.path: ...``.
"""
from __future__ import annotations

import copy
import itertools
import os
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (BaseModel, ConfigDict, Field, ValidationError, field_validator,
                      model_validator)

from control.reference import PulseShape

BUILTIN = "builtin:"
_CHANNEL = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*\.[A-Za-z_][A-Za-z0-9_.\[\]]*$")
_CONNECTION = re.compile(r"^\s*(\S+)\s*->\s*(\S+)\s*$")


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the file and the field."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _channel(value: str) -> str:
    if not isinstance(value, str) or not _CHANNEL.match(value):
        raise ValueError(f"'{value}' is not of the form <fmu>.<variable>")
    return value


def split_channel(channel: str) -> tuple[str, str]:
    fmu, _, var = channel.partition(".")
    return fmu, var


class FMUSpec(Strict):
    path: str = Field(description="FMU file, relative to the scenario file, or builtin:<Model>")
    parameters: dict[str, float | int | bool] = Field(default_factory=dict)


class Limit(Strict):
    channel: str
    min: float | None = None
    max: float | None = None

    @field_validator("channel")
    @classmethod
    def _check_channel(cls, v: str) -> str:
        return _channel(v)

    @model_validator(mode="after")
    def _ordered(self):
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"min {self.min} is above max {self.max}")
        return self


DEFAULT_LIMITS = {
    "position": Limit(channel="Motor.position", min=0.0, max=2.6),
    "velocity": Limit(channel="Motor.velocity", min=-100.0, max=100.0),
    "current": Limit(channel="Motor.current", min=-10.0, max=10.0),
    "icp": Limit(channel="Phantom.icp", min=0.0, max=40.0),
}


class PlantSpec(Strict):
    fmus: dict[str, FMUSpec] = Field(min_length=1, description="stepped in this order")
    connections: list[str] = Field(default_factory=list)
    communication_step: float = Field(0.001, gt=0.0, le=0.1)
    inputs: dict[str, float] = Field(default_factory=dict, description="constant inputs")
    noise: dict[str, float] = Field(default_factory=dict, description="measurement noise std")
    limits: dict[str, Limit] = Field(default_factory=lambda: dict(DEFAULT_LIMITS))
    record: list[str] | None = None

    @field_validator("limits")
    @classmethod
    def _merge_limits(cls, v: dict[str, Limit]) -> dict[str, Limit]:
        return {**DEFAULT_LIMITS, **v}  # a scenario overrides or adds; the defaults stay

    @field_validator("connections")
    @classmethod
    def _connections(cls, v: list[str]) -> list[str]:
        for c in v:
            m = _CONNECTION.match(c) if isinstance(c, str) else None
            if not m:
                raise ValueError(f"connection '{c}' is not of the form 'A.out -> B.in'")
            _channel(m.group(1)), _channel(m.group(2))
        return v

    @field_validator("inputs", "noise")
    @classmethod
    def _keys_are_channels(cls, v: dict[str, float]) -> dict[str, float]:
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
    def links(self) -> list[tuple[str, str, str, str]]:
        out = []
        for c in self.connections:
            src, dst = _CONNECTION.match(c).groups()
            out.append((*split_channel(src), *split_channel(dst)))
        return out

    @model_validator(mode="after")
    def _wiring(self):
        names = set(self.fmus)
        targets: dict[str, str] = {}
        for c in self.connections:
            src, dst = _CONNECTION.match(c).groups()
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


class ControllerSpec(Strict):
    type: Literal["none", "python", "pid", "mpc", "offset_free_mpc"] = "none"
    period: float = Field(0.01, gt=0.0, le=1.0)
    class_: str | None = Field(None, alias="class", description="module:Class for type python")
    actuator: str = "Motor.current"
    measurements: list[str] = Field(default_factory=lambda: ["Motor.position", "Phantom.ecg"])
    model: str | None = Field(None, description="identified model file (MPC), relative")
    options: dict[str, Any] = Field(default_factory=dict)

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @field_validator("actuator")
    @classmethod
    def _act(cls, v):
        return _channel(v)

    @field_validator("measurements")
    @classmethod
    def _meas(cls, v):
        for k in v:
            _channel(k)
        return v

    @model_validator(mode="after")
    def _python_needs_class(self):
        if self.type == "python" and not self.class_:
            raise ValueError("type 'python' needs 'class: module:Class'")
        if self.class_ and not re.match(r"^[\w.]+:\w+$", self.class_):
            raise ValueError(f"class '{self.class_}' is not of the form module:Class")
        return self


class ReferenceSpec(Strict):
    baseline_mm: float = Field(0.63, ge=0.0)
    delay_s: float = Field(0.06, ge=0.0, le=1.0)
    rise_s: float = Field(0.06, gt=0.0, le=1.0)
    up_s: float = Field(0.04, ge=0.0, le=1.0)
    fall_s: float = Field(0.06, gt=0.0, le=1.0)
    magnitude_mm: float = Field(1.0, ge=0.0)
    neg_magnitude_mm: float = Field(0.0, ge=0.0)
    down_s: float = Field(0.05, ge=0.0, le=1.0)

    def shape(self) -> PulseShape:
        return PulseShape(**self.model_dump())


class LearningSpec(Strict):
    iterations: int = Field(20, ge=1, le=200)
    random_points: int = Field(5, ge=1)
    beta: float = Field(2.0, gt=0.0)
    cost_lambda: float = Field(1.0, ge=0.0)
    delay_s: tuple[float, float] = (0.0, 0.2)
    magnitude_mm: tuple[float, float] = (0.2, 1.25)
    periods: int = Field(5, ge=1)
    epsilon_mm: float = Field(0.01, gt=0.0)
    max_settle_periods: int = Field(30, ge=1)
    baseline_periods: int = Field(5, ge=1)
    final_periods: int = Field(10, ge=1)
    energy: Literal["mean", "sum"] = Field("mean", description="E of the cost: sum or mean of p_i^2")

    @model_validator(mode="after")
    def _bounds(self):
        for name in ("delay_s", "magnitude_mm"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: lower bound {lo} must be below upper bound {hi}")
        if self.random_points > self.iterations:
            raise ValueError("random_points must not exceed iterations")
        return self


class OutputSpec(Strict):
    dir: str = "runs"
    flush_every: float = Field(1.0, gt=0.0, le=1.0, description="simulated seconds")
    record_every: int = Field(1, ge=1, description="record every n-th communication step")


class Scenario(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_.=-]{1,80}$")
    duration: float = Field(gt=0.0, le=86400.0)
    seed: int = Field(0, ge=0, lt=2**63)
    plant: PlantSpec
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    reference: ReferenceSpec | None = None
    learning: LearningSpec | None = None
    output: OutputSpec = Field(default_factory=OutputSpec)
    sweep: dict[str, list[Any]] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self):
        h = self.plant.communication_step
        ratio = self.controller.period / h
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(f"controller.period {self.controller.period} s is not a whole "
                             f"multiple of plant.communication_step {h} s")
        if self.duration < h:
            raise ValueError(f"duration {self.duration} s is shorter than one communication step")
        if self.controller.type not in ("none", "python"):  # python ones declare their own
            act_fmu = split_channel(self.controller.actuator)[0]
            if act_fmu not in self.plant.fmus:
                raise ValueError(f"controller.actuator: no FMU named '{act_fmu}'")
            for m in self.controller.measurements:
                if split_channel(m)[0] not in self.plant.fmus:
                    raise ValueError(f"controller.measurements: no FMU named '{split_channel(m)[0]}'")
        lim = self.plant.limits.get("position")
        if self.reference is not None and lim is not None:
            r = self.reference
            if lim.max is not None and r.baseline_mm + r.magnitude_mm > lim.max:
                raise ValueError(f"reference.magnitude_mm: baseline {r.baseline_mm} + magnitude "
                                 f"{r.magnitude_mm} = {r.baseline_mm + r.magnitude_mm:.4g} mm breaks "
                                 f"the position limit {lim.max} mm")
            if lim.min is not None and r.baseline_mm - r.neg_magnitude_mm < lim.min:
                raise ValueError(f"reference.neg_magnitude_mm: baseline {r.baseline_mm} - "
                                 f"{r.neg_magnitude_mm} is below the position limit {lim.min} mm")
        if self.learning is not None and lim is not None and lim.max is not None:
            base = self.reference.baseline_mm if self.reference else 0.63
            if base + self.learning.magnitude_mm[1] > lim.max:
                raise ValueError(f"learning.magnitude_mm: upper bound {self.learning.magnitude_mm[1]} "
                                 f"mm breaks the position limit {lim.max} mm")
        return self


# ------------------------------------------------------------------------------------
def _one_line(text: str) -> str:
    """Errors are one line: control characters from user keys and values are escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _loc(loc: tuple) -> str:
    return ".".join(_one_line(str(p)) for p in loc)


def _explain(err: ValidationError, source: str) -> ScenarioError:
    errs = err.errors()
    first = errs[0]
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    where = f"{_loc(first['loc'])}: " if first["loc"] else ""
    return ScenarioError(f"{source}: {where}{_one_line(msg)}{more}")


def parse_scenario(data: Any, source: str = "scenario", base_dir: Path | None = None) -> "Loaded":
    """Validate one scenario mapping (sweeps not yet expanded)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: the scenario must be a mapping of keys, got {type(data).__name__}")
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise _explain(exc, source) from None
    return Loaded(scenario, data, source, base_dir or Path.cwd())


def load_scenario_text(text: str, source: str = "scenario", base_dir: Path | None = None) -> "Loaded":
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark else source
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ScenarioError(f"{where}: YAML syntax error: {problem}") from None
    return parse_scenario(data, source, base_dir)


def load_scenario(path: Path | str) -> "Loaded":
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read the scenario ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: the scenario is not UTF-8 text") from None
    return load_scenario_text(text, path.name, path.parent.resolve())


class Loaded:
    """A validated scenario with its raw data (for sweeps) and where it came from."""

    def __init__(self, scenario: Scenario, raw: dict, source: str, base_dir: Path):
        self.scenario = scenario
        self.raw = raw
        self.source = source
        self.base_dir = base_dir

    @property
    def text(self) -> str:
        return yaml.safe_dump(self.raw, sort_keys=False)

    def fmu_path(self, name: str) -> Path:
        """Resolve plant.fmus.<name>.path: builtin:<Model> or relative to the scenario file."""
        spec = self.scenario.plant.fmus[name].path
        if spec.startswith(BUILTIN):
            return builtin_fmu(spec[len(BUILTIN):])
        p = Path(spec).expanduser()
        return p if p.is_absolute() else (self.base_dir / p)

    def expand(self) -> list[tuple[str, "Loaded"]]:
        """One (run name, scenario) per point of the sweep grid; no sweep: itself."""
        sweep = self.scenario.sweep
        if not sweep:
            return [(self.scenario.name, self)]
        keys = list(sweep)
        runs = []
        for values in itertools.product(*(sweep[k] for k in keys)):
            raw = copy.deepcopy(self.raw)
            raw.pop("sweep")
            label = []
            for key, value in zip(keys, values):
                _assign(raw, key, value, self.source)
                label.append(f"{key.rsplit('.', 1)[-1]}={_slug(value)}")
            name = f"{self.scenario.name}-" + "-".join(label)
            raw["name"] = name[:80]
            runs.append((raw["name"], parse_scenario(raw, f"{self.source} (sweep {', '.join(label)})",
                                                     self.base_dir)))
        return runs


def _slug(value: Any) -> str:
    s = str(value).removeprefix(BUILTIN)
    s = Path(s).stem if "/" in s else s
    return re.sub(r"[^A-Za-z0-9_.]", "_", s)[:24]


def _assign(raw: dict, dotted: str, value: Any, source: str) -> None:
    """Set raw[a][b][c] = value for dotted 'a.b.c'; missing mappings are created and the
    result is validated like any scenario, so a wrong path is reported by its name."""
    node = raw
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        if not isinstance(node, dict):
            raise ScenarioError(f"{source}: sweep.{dotted}: '{'.'.join(parts[:i])}' is not a mapping")
        if i == len(parts) - 1:
            node[part] = value
        else:
            node = node.setdefault(part, {})


def builtin_fmu(model: str) -> Path:
    """A catalogued model's FMU, built (or reused) in $ICPWB_FMU_DIR or ./fmus."""
    from models_fmu.build import CATALOG, build_all

    if model not in {s.name for s in CATALOG}:
        raise ScenarioError(f"builtin:{model}: no such built-in model; known: "
                            f"{', '.join(s.name for s in CATALOG)}")
    out = Path(os.environ.get("ICPWB_FMU_DIR", "fmus"))
    return build_all(out, models=[model], log=lambda m: None)[model]


SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"
PLANT_ONLY = SCENARIO_DIR / "plant_only.yaml"
DEFAULT_SCENARIO = SCENARIO_DIR / "modulation_90bpm.yaml"  # the workbench's main job
