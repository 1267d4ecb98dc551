"""Input signals of a scenario: a constant, steps, a ramp, a sine, a table (inline or
CSV, held or interpolated) or a seeded random walk.

A signal is sampled once, before the run, at every communication point (`sample`), so
the stepping loop only copies one value per step into the bus. The samples are a pure
function of the spec, the time grid and the seed: the same seed gives the same profile.

    plant:
      inputs:
        Brain.heart_rate: {ramp: {from: 60, to: 120, start_s: 10, duration_s: 60}}
        Drive.offset: 0.0
"""
from __future__ import annotations

import csv
import hashlib
import io
import math
import os
import stat
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from icpwb.cosim.values import Finite


F = Finite


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class Steps(_Spec):
    """[[t0, v0], [t1, v1], ...]: v_i from t_i on (v0 before t0 too)."""
    points: list[tuple[F, F]] = Field(min_length=1)

    @model_validator(mode="after")
    def _ordered(self):
        times = [t for t, _ in self.points]
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError("step times must increase")
        return self

    def sample(self, t: np.ndarray, rng_seed: int) -> np.ndarray:
        times = np.array([p[0] for p in self.points])
        values = np.array([p[1] for p in self.points])
        return values[np.clip(np.searchsorted(times, t, side="right") - 1, 0, None)]


class Ramp(_Spec):
    """`from_` until start_s, linearly to `to` over duration_s, then `to`."""
    from_: F = Field(alias="from")
    to: F
    start_s: F = Field(0.0, ge=0.0)
    duration_s: F = Field(gt=0.0)

    def sample(self, t: np.ndarray, rng_seed: int) -> np.ndarray:
        x = np.clip((t - self.start_s) / self.duration_s, 0.0, 1.0)
        return self.from_ + (self.to - self.from_) * x


class Sine(_Spec):
    mean: F = 0.0
    amplitude: F
    period_s: F = Field(gt=0.0)
    phase_rad: F = 0.0

    def sample(self, t: np.ndarray, rng_seed: int) -> np.ndarray:
        return self.mean + self.amplitude * np.sin(2.0 * np.pi * t / self.period_s + self.phase_rad)


class Table(_Spec):
    """time/value columns given inline or read from a CSV file (header `time,value`)."""
    time: list[F] | None = None
    value: list[F] | None = None
    csv: str | None = Field(None, description="relative to the scenario file")
    interpolation: Literal["hold", "linear"] = "linear"

    @model_validator(mode="after")
    def _one_source(self):
        inline = self.time is not None or self.value is not None
        if inline == (self.csv is not None):
            raise ValueError("give either time and value, or csv")
        if inline:
            _check_columns(self.time or [], self.value or [])
        return self

    def columns(self, base_dir: Path) -> tuple[np.ndarray, np.ndarray]:
        if self.csv is None:
            return np.array(self.time), np.array(self.value)
        return read_csv(base_dir / self.csv)

    def sample(self, t: np.ndarray, rng_seed: int, base_dir: Path = Path(".")) -> np.ndarray:
        times, values = self.columns(base_dir)
        if self.interpolation == "linear":
            return np.interp(t, times, values)
        return values[np.clip(np.searchsorted(times, t, side="right") - 1, 0, None)]


class RandomWalk(_Spec):
    """start + a Gaussian random walk (std per sqrt(second)), reflected into [min, max]."""
    start: F
    std_per_sqrt_s: F = Field(ge=0.0)
    min: F | None = None
    max: F | None = None

    @model_validator(mode="after")
    def _bounds(self):
        if self.min is not None and self.max is not None and not self.min < self.max:
            raise ValueError(f"min {self.min} must be below max {self.max}")
        return self

    def sample(self, t: np.ndarray, rng_seed: int) -> np.ndarray:
        rng = np.random.default_rng(rng_seed)
        dt = np.diff(t, prepend=t[0])
        x = self.start + np.cumsum(rng.standard_normal(t.size) * self.std_per_sqrt_s * np.sqrt(dt))
        lo = -np.inf if self.min is None else self.min
        hi = np.inf if self.max is None else self.max
        if np.isfinite(lo) and np.isfinite(hi):  # reflect at the bounds
            span = hi - lo
            y = np.mod(x - lo, 2.0 * span)
            return lo + np.where(y > span, 2.0 * span - y, y)
        return np.clip(x, lo, hi)


_KINDS = {"steps": Steps, "ramp": Ramp, "sine": Sine, "table": Table, "random_walk": RandomWalk}


class Signal(_Spec):
    """Exactly one of the kinds below."""
    steps: Steps | None = None
    ramp: Ramp | None = None
    sine: Sine | None = None
    table: Table | None = None
    random_walk: RandomWalk | None = None

    @model_validator(mode="before")
    @classmethod
    def _steps_as_list(cls, data):
        if isinstance(data, dict) and isinstance(data.get("steps"), list):
            data = dict(data, steps={"points": data["steps"]})
        return data

    @model_validator(mode="after")
    def _exactly_one(self):
        given = [k for k in _KINDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"a signal is one of {', '.join(_KINDS)}; got "
                             f"{', '.join(given) or 'none'}")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in _KINDS if getattr(self, k) is not None)

    def sample(self, t: np.ndarray, seed: int, channel: str, base_dir: Path = Path(".")) -> np.ndarray:
        """Values at times t; a random walk draws from (seed, channel) alone."""
        spec = getattr(self, self.kind)
        sub = int.from_bytes(hashlib.sha256(f"{seed}:{channel}".encode()).digest()[:8], "little")
        if isinstance(spec, Table):
            return spec.sample(t, sub, base_dir)
        return spec.sample(t, sub)


def _check_columns(time: list[float], value: list[float]) -> None:
    if len(time) != len(value) or len(time) < 1:
        raise ValueError(f"time and value need the same, non-zero length "
                         f"(got {len(time)} and {len(value)})")
    if any(b <= a for a, b in zip(time, time[1:])):
        raise ValueError("table times must increase")


def _whole(text: str) -> int | None:
    """The integer a CSV cell writes without a point or an exponent (None: not one)."""
    try:
        return int(text.strip())
    except ValueError:
        return None


MAX_TABLE_BYTES = 64 * 2**20  # a signal table file; a longer profile belongs in an FMU


def read_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A two-column CSV (header time,value) as arrays; errors name the file and line.
    Only a regular file of at most MAX_TABLE_BYTES is read (not a device or a pipe)."""
    try:
        with open(path, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise ValueError(f"{path}: the signal table is not a regular file")
            data = fh.read(MAX_TABLE_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the signal table ({exc.strerror})") from None
    if len(data) > MAX_TABLE_BYTES:
        raise ValueError(f"{path}: the signal table is larger than {MAX_TABLE_BYTES // 2**20} MB")
    try:
        rows = list(csv.reader(io.StringIO(data.decode())))
    except UnicodeDecodeError:
        raise ValueError(f"{path}: the signal table is not text (UTF-8)") from None
    if not rows or [c.strip() for c in rows[0][:2]] != ["time", "value"]:
        raise ValueError(f"{path}: the first line must be the header 'time,value'")
    times, values = [], []
    for i, row in enumerate(rows[1:], start=2):
        try:
            t, v = float(row[0]), float(row[1])
        except (IndexError, ValueError):
            raise ValueError(f"{path}:{i}: expected two numbers, got {row!r}") from None
        if not (math.isfinite(t) and math.isfinite(v)):
            raise ValueError(f"{path}:{i}: values must be finite")
        if abs(v) >= 2**53 and _whole(row[1]) not in (None, v):  # 2**53 + 1 is no float64
            raise ValueError(f"{path}:{i}: {row[1].strip()} is beyond 2**53: a float64 cannot hold it exactly")
        times.append(t)
        values.append(v)
    try:
        _check_columns(times, values)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return np.array(times), np.array(values)


def sample_inputs(inputs: dict, t: np.ndarray, seed: int,
                  base_dir: Path = Path(".")) -> dict[str, np.ndarray]:
    """Each signal of `plant.inputs` (constants are left out) sampled at times t."""
    return {ch: spec.sample(t, seed, ch, base_dir) for ch, spec in inputs.items()
            if isinstance(spec, Signal)}


def record_inputs(file, inputs: dict, samples: dict[str, np.ndarray], t: np.ndarray,
                  units: dict[str, str]) -> None:
    """The sampled signals (`samples`, at times t) as /signals/<channel> beside
    /signals/time, each with its spec (JSON, from `inputs`) and unit: the profile a run
    was driven by, read back without the scenario."""
    import json

    if not samples:
        return
    group = file.require_group("signals")
    group.create_dataset("time", data=t).attrs["unit"] = "s"
    for ch, values in samples.items():
        ds = group.create_dataset(ch, data=values)
        ds.attrs["unit"] = units.get(ch, "")
        ds.attrs["spec"] = json.dumps(inputs[ch].model_dump(exclude_none=True, by_alias=True))
