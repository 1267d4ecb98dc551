"""Strict value types shared by the scenario schema and plug-in option models: a boolean
is no number, a number must be finite, and unknown keys are refused."""
from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _no_bool(v: Any) -> Any:
    """Numbers only: YAML's true and the text "20" are refused, not converted; so is a
    whole number that a float64 cannot hold (2**53 + 1 would silently become 2**53)."""
    if isinstance(v, bool):
        raise ValueError("a number is expected, not a boolean")
    if isinstance(v, (str, bytes)):
        raise ValueError(f"a number is expected, not the text {v!r} (write it without quotes)")
    if isinstance(v, int) and abs(v) > 2**53 and float(v) != v:
        raise ValueError(f"{v} is beyond 2**53: a float64 cannot hold it exactly")
    return v


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError(f"must be finite, got {v}")
    return v


Number = Annotated[float, BeforeValidator(_no_bool)]  # true is not 1
Finite = Annotated[float, BeforeValidator(_no_bool), AfterValidator(_finite)]
Count = Annotated[int, BeforeValidator(_no_bool)]
