"""FMI variable types on the bus: kinds, value checks, connection rules and typed ports.

The bus is one float64 array. Every scalar type an FMU exchanges is carried there as a
float64: Real (FMI 2) / Float64 / Float32, Integer (FMI 2) / Int8..UInt64, Boolean (0 or
1) and Enumeration (the item's value). A float64 holds every integer up to 2**53.

64-bit integers (Int64, UInt64 and FMI 3 Enumerations, whose FMI buffers are int64 or
uint64: `wide`) are carried exactly at any value of their type by a side path: beside
the bus lies `xbus`, one raw 8-byte cell per bus slot. A 64-bit output port's FMI buffer
is its slice of xbus (the FMI get writes the exact value there; the bus slot gets its
nearest float64); a 64-bit constant input holds its exact value in its cell; a 64-bit
input fed by a 64-bit output of the same type without a transformation, or by a
constant, copies the 8 bytes from the source's cell (`TypedPort.carry_exact`), and a
64-bit output is recorded from its cell (an int64 / uint64 HDF5 dataset). Where such a
value must be read as a float64 (a controller measurement, a Real input, a limit, a
connection with a transformation, a converted role channel), the output is checked
when it is read: a value beyond 2**53 is refused in one line naming the variable and
what needs the float (`TypedPort.inexact`), never rounded. A signal table is floats:
its samples for a 64-bit input are whole numbers up to 2**53 (`check_value`).
String, Binary and Clock variables and arrays are not on the bus (Strings can be set as
parameters).

Connection rules (`connection_rule`), source kind -> destination kind:
- Real -> Real, Integer -> Real and Boolean -> Real (false 0, true 1) are allowed.
- Integer -> Integer and Boolean -> Integer are allowed when every value of the source
  type fits the destination type (Int8 -> Int32 yes, Int32 -> Int8 no).
- Real -> Integer is refused unless the connection says how to round (`round: nearest`,
  `floor`, `ceil` or `truncate`); the rounded value is then checked against the
  destination's range at every step.
- Boolean -> Boolean; Enumeration -> Enumeration of the same declared type (same items).
- Everything else is refused with a message naming both types.

Values set from a scenario (parameters, constant inputs) are checked, never rounded:
2.7 is no Integer, true no Real, 300 no UInt8, 'Fast' an Enumeration only if it has
that item (`check_value`).
"""
from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from ctypes import c_uint
from dataclasses import dataclass, field

import numpy as np

from icpwb.errors import FMUError, WorkbenchError

REAL, INTEGER, BOOLEAN, ENUMERATION, STRING, BINARY, CLOCK = (
    "Real", "Integer", "Boolean", "Enumeration", "String", "Binary", "Clock")

_KIND = {"Real": REAL, "Float64": REAL, "Float32": REAL,
         "Integer": INTEGER, "Int8": INTEGER, "UInt8": INTEGER, "Int16": INTEGER,
         "UInt16": INTEGER, "Int32": INTEGER, "UInt32": INTEGER, "Int64": INTEGER,
         "UInt64": INTEGER, "Boolean": BOOLEAN, "Enumeration": ENUMERATION, "String": STRING,
         "Binary": BINARY, "Clock": CLOCK}

# Range of each integer type (FMI 2 Integer and Enumeration are 32-bit, FMI 3 Enumeration 64).
RANGE = {"Integer": (-2**31, 2**31 - 1), "Int8": (-2**7, 2**7 - 1), "UInt8": (0, 2**8 - 1),
         "Int16": (-2**15, 2**15 - 1), "UInt16": (0, 2**16 - 1), "Int32": (-2**31, 2**31 - 1),
         "UInt32": (0, 2**32 - 1), "Int64": (-2**63, 2**63 - 1), "UInt64": (0, 2**64 - 1),
         "Boolean": (0, 1)}

_ROUND_FN = {"nearest": np.rint, "floor": np.floor, "ceil": np.ceil, "truncate": np.trunc}

_WIDE = {"Int64": "i8", "UInt64": "u8"}
EXACT = 2**53  # a float64 holds every integer of magnitude up to this, and not all beyond


def converted(x: np.ndarray, scale, shift, names, what: str) -> np.ndarray:
    """x * scale + shift (a unit conversion or a connection's transformation); a value it
    would overflow, or a NaN it would make, is an FMUError naming the variable, not a
    numpy warning. The check costs one isfinite over the result: np.errstate around
    every tick's conversion would cost more than the conversion."""
    try:
        y = x * scale + shift
    except FloatingPointError:  # a caller's own errstate(all="raise")
        y = None
    if y is not None and np.isfinite(y).all():
        return y
    with np.errstate(all="ignore"):
        y = np.asarray(x * scale + shift)
        x = np.broadcast_to(x, y.shape)
        lost = (np.isfinite(x) & ~np.isfinite(y)) | (~np.isnan(x) & np.isnan(y))
    if not lost.any():  # non-finite in, non-finite out: the producer is named elsewhere
        return y
    j = int(np.argmax(lost))
    factor = np.broadcast_to(scale, y.shape)[j]
    raise FMUError(f"{what} {names[j]} = {float(x[j])!r} gives {float(y[j])!r} after its "
                   f"conversion (x {float(factor):g} + {float(np.broadcast_to(shift, y.shape)[j]):g}; "
                   f"overflow or invalid value)")


def first_inexact(typed: np.ndarray, checked: np.ndarray | None = None) -> int | None:
    """The index of the first Int64/UInt64 value a float64 cannot hold exactly (None:
    every value fits); `checked` (a boolean mask): only those entries are looked at."""
    if typed.dtype.kind == "u" and typed.dtype.itemsize == 8:
        bad = typed > EXACT
    elif typed.dtype.kind == "i" and typed.dtype.itemsize == 8:
        bad = (typed > EXACT) | (typed < -EXACT)
    else:
        return None
    if checked is not None:
        bad &= checked
    return int(np.argmax(bad)) if bad.any() else None


def wide(v) -> str | None:
    """The numpy dtype ("i8" or "u8") of a variable whose FMI buffer is a 64-bit integer
    (Int64, UInt64, an FMI 3 Enumeration), carried exactly by the side path; None for
    every other type (a float64 holds all its values)."""
    if v.type == "Enumeration":
        return "i8" if getattr(v, "fmi3", False) else None
    return _WIDE.get(v.type)


def kind(fmi_type: str) -> str:
    return _KIND.get(fmi_type, fmi_type)


def value_range(v) -> tuple[int, int] | None:
    """The integer range of a variable (Enumeration: 32-bit in FMI 2, 64-bit in FMI 3)."""
    if v.type == "Enumeration":
        return RANGE["Int64"] if v.fmi3 else RANGE["Integer"]
    return RANGE.get(v.type)


def float_range(v) -> tuple[float, float] | None:
    """value_range as the floats within it that a rounded float input is checked against:
    float(2**63 - 1) is 2**63, which no Int64 holds, so the bounds are rounded inwards."""
    rng = value_range(v)
    if rng is None:
        return None
    lo, hi = (float(x) for x in rng)
    return (lo if lo >= rng[0] else float(np.nextafter(lo, np.inf)),
            hi if hi <= rng[1] else float(np.nextafter(hi, -np.inf)))


def on_bus(v) -> str | None:
    """Why variable v cannot be exchanged over the bus (None: it can)."""
    k = kind(v.type)
    if k in (STRING, BINARY, CLOCK):
        return f"{v.type} variables cannot be exchanged (only set as parameters)" if k == STRING \
            else f"{v.type} variables are not supported"
    if v.shape:
        return f"array variables are not supported (dimensions {'x'.join(map(str, v.shape))})"
    return None


def record_dtype(v) -> str:
    """The HDF5 dtype a recorded output of this variable gets."""
    k = kind(v.type)
    if k == BOOLEAN:
        return "bool"
    if k == ENUMERATION:
        return "i8" if v.fmi3 else "i4"
    if k == INTEGER:
        t = "Int32" if v.type == "Integer" else v.type
        return np.dtype(t.lower()).str[1:]
    return "f8"


# -------------------------------------------------------------------- value checks
def check_value(v, value) -> tuple[str, object] | str:
    """(kind, value) for a value the scenario gives variable v, or why it does not fit.
    Enumerations take their item's value or its name."""
    k = kind(v.type)
    if k == ENUMERATION:
        items = dict(v.items)
        if isinstance(value, str):
            if value not in items:
                return f"{v.type} has no item '{value}' (items: {', '.join(items) or 'none'})"
            return ENUMERATION, items[value]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                (isinstance(value, float) and not value.is_integer()):
            return f"{v.type} variable needs an item name or a whole number"
        if items and int(value) not in items.values():
            return (f"{int(value)} is not a value of {v.declared or 'the enumeration'} "
                    f"({', '.join(f'{n}={i}' for n, i in items.items())})")
        return ENUMERATION, int(value)
    if k == INTEGER:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                (isinstance(value, float) and not value.is_integer()):
            return f"{v.type} variable needs a whole number"
        lo, hi = RANGE[v.type]
        if not lo <= value <= hi:
            return f"out of the {v.type} range {lo}..{hi}"
        if isinstance(value, float) and abs(value) > EXACT:  # YAML's 1.0e+18: already rounded
            return f"{value!r} is a float beyond 2**53: write the whole number without a decimal point or exponent"
        return INTEGER, int(value)
    if k == BOOLEAN:
        return (BOOLEAN, value) if isinstance(value, bool) else f"{v.type} variable needs true or false"
    if k == STRING:
        return (STRING, value) if isinstance(value, str) else f"{v.type} variable needs text"
    if k != REAL:
        return f"{v.type} variables cannot be set"
    if isinstance(value, str):  # YAML 1.1 reads 1.0e7 (no exponent sign) as text
        try:
            value = float(value)
        except ValueError:
            return f"{v.type} variable needs a number"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{v.type} variable needs a number"
    if not math.isfinite(value):
        return f"{v.type} variable needs a finite number"
    return REAL, float(value)


# -------------------------------------------------------------------- connection rules
def connection_rule(src, dst, rounding: str | None) -> str | None:
    """Why src (an output) cannot feed dst (an input) with this rounding (None: it can)."""
    sk, dk = kind(src.type), kind(dst.type)
    both = f"{src.type} output cannot feed a {dst.type} input"
    if rounding is not None and not (sk == REAL and dk == INTEGER):
        return f"round: {rounding} applies only to a Real output feeding an Integer input ({src.type} -> {dst.type})"
    if dk == REAL:
        return None if sk in (REAL, INTEGER, BOOLEAN) else both
    if dk == INTEGER:
        if sk == REAL:
            return None if rounding else (f"{both} unless the connection says how to round "
                                          f"(round: nearest, floor, ceil or truncate)")
        if sk in (INTEGER, BOOLEAN):
            (slo, shi), (dlo, dhi) = value_range(src), value_range(dst)
            return None if dlo <= slo and shi <= dhi else \
                f"{both}: not every {src.type} value fits ({dlo}..{dhi})"
        return both
    if dk == BOOLEAN:
        return None if sk == BOOLEAN else both
    if dk == ENUMERATION:
        if sk != ENUMERATION:
            return both
        if src.declared != dst.declared and dict(src.items) != dict(dst.items):
            return (f"Enumeration {src.declared} output cannot feed an Enumeration "
                    f"{dst.declared} input (different items)")
        return None
    return both


# -------------------------------------------------------------------- raw entry points
class Unsupported(WorkbenchError):
    """A compiled stepper cannot step this instance or port (the message says why)."""


def address(fn) -> int:
    """The address of a ctypes function (or of any ctypes pointer)."""
    return ctypes.cast(fn, ctypes.c_void_p).value


@dataclass(frozen=True)
class RawCall:
    """One FMI get or set call with plain addresses: fn(comp, vrs, n, typed[, n])."""

    port: object  # the port it belongs to: its `call_failed` words a failure
    fn: int
    comp: int
    vrs: int
    n: int
    n_values: bool  # FMI 3: nValues after the buffer
    typed: np.ndarray  # the buffer of the FMI type (`values` itself for float64)
    values: np.ndarray  # the float64 values (a bus slice or a staging array)
    exact: np.ndarray | None = None  # 64-bit ports: TypedPort.carry_exact's cells (None: none)


@dataclass(frozen=True)
class EntryPoints:
    """What a compiled stepper calls to step one instance, as plain addresses.

    kind: `fmi2_cs` (fmi2DoStep), `fmi3_cs` (fmi3DoStep with its four out-arguments),
    `me_fixed` (an ME FMU integrated with fixed euler / rk4 sub-steps: setTime,
    setContinuousStates, getDerivatives over the instance's x, xt, dx), or `callback` (the
    stepper calls the instance's `do_step`; `reason` says why; an ME instance integrated
    by CVode also gives its raw calls and `native_rhs`, which installs compiled
    right-hand side and root functions in its integrator)."""

    kind: str
    comp: int
    do_step: int = 0
    step_out: tuple[int, int, int, int] = (0, 0, 0, 0)  # eventHandlingNeeded, terminate, early, last
    set_time: int = 0
    set_x: int = 0
    get_dx: int = 0
    get_z: int = 0
    nx: int = 0
    nz: int = 0
    rk4: bool = False
    sub: float = 0.0  # me_fixed: the sub-step (0: the communication step)
    x: np.ndarray | None = None
    xt: np.ndarray | None = None
    dx: np.ndarray | None = None
    reason: str = ""
    native_rhs: Callable[[int, int, object], None] | None = None


# -------------------------------------------------------------------- typed ports
@dataclass
class PortSpec:
    """How to exchange one group of variables that share an FMI getter and setter."""

    get: object  # ctypes function of the library (its address is what the port calls)
    set: object
    ctype: object  # ctypes element type of the FMI call
    dtype: str  # numpy dtype of that buffer
    n_values: bool  # FMI 3: the call takes nValues after the buffer
    integer_range: tuple[int, int] | None = None
    label: str = ""


_PROTO = {False: ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                                  ctypes.c_void_p),
          True: ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                                 ctypes.c_void_p, ctypes.c_size_t)}


def raw(fn, n_values: bool):
    """A getter/setter called with plain addresses (the cheapest ctypes call)."""
    return _PROTO[n_values](ctypes.cast(fn, ctypes.c_void_p).value)


class TypedPort:
    """One FMI getter/setter over fixed value references; its values are float64.

    `values` is a float64 array (a slice of the bus for outputs, of a staging array for
    inputs); the FMI call reads or writes a buffer of the FMI type, which is `values`
    itself when that type is float64 (no copy), else its own array or, for a 64-bit
    integer port given `typed` (the raw uint64 cells parallel to `values`: the master's
    xbus), that slice of `typed`. The call gets plain addresses, bound once: a get or
    set is one ctypes call and, for other types, one numpy copy.

    A 64-bit integer port may carry values exactly (`carry_exact`): an input entry then
    copies its 8 bytes from an xbus cell instead of converting its float value; an
    output entry that nothing reads as a float64 is not checked against 2**53.
    """

    def __init__(self, fmu, spec: PortSpec, vrs: list[int], values: np.ndarray,
                 names: list[str] | None = None, typed: np.ndarray | None = None):
        self.fmu, self.spec = fmu, spec
        self.n = len(vrs)
        self.names = list(names) if names else [f"vr {vr}" for vr in vrs]
        self.vrs = (c_uint * max(self.n, 1))(*vrs)
        if values.dtype != np.float64 or not values.flags.c_contiguous or len(values) < self.n:
            raise ValueError("a port's values must be a contiguous float64 array of its size")
        self.values = values[: self.n]
        self._keep = values
        dtype = np.dtype(spec.dtype)
        self.alias = dtype == np.float64
        self.wide = dtype.kind in "iu" and dtype.itemsize == 8
        if self.alias:
            self.typed = self.values
        elif self.wide and typed is not None:
            if typed.dtype != np.uint64 or not typed.flags.c_contiguous or len(typed) < self.n:
                raise ValueError("a port's typed cells must be a contiguous uint64 array of its size")
            self.typed = typed[: self.n].view(dtype)
        else:
            self.typed = np.zeros(max(self.n, 1), dtype=dtype)[: self.n]
        self.exact: np.ndarray | None = None  # carry_exact: per entry, an xbus cell or -1
        self.uses: list[str | None] = [None] * self.n  # what reads each output as a float
        self._checked: np.ndarray | None = None  # outputs: the entries checked against 2**53
        self._floats = self._x_dst = self._x_src = self._xbus = None
        self._get, self._set = raw(spec.get, spec.n_values), raw(spec.set, spec.n_values)
        args = (fmu._comp, ctypes.addressof(self.vrs), self.n, self.typed.ctypes.data)
        self._args = args + (self.n,) if spec.n_values else args
        self._log = type(fmu.log)  # MessageLog: its `seq` numbers the messages

    prep = None  # no input preparation: a plain copy

    def carry_exact(self, xbus: np.ndarray, exact: np.ndarray, uses: list[str | None] | None = None,
                    inputs: bool = True) -> None:
        """Carry this 64-bit port's values exactly. Inputs: entry j copies xbus[exact[j]]
        (the 8 bytes of its source), -1: converted from its float value. Outputs (read into
        their xbus cells, `typed`): entry j with exact[j] >= 0 is read by nothing as a
        float; -1: something is (`uses[j]` says what), so a value beyond 2**53 is refused."""
        if not self.wide:
            return
        exact = np.asarray(exact, dtype=np.int64)
        if len(exact) != self.n:
            raise ValueError("carry_exact needs one entry per variable of the port")
        self.exact = exact
        if inputs:
            x = np.flatnonzero(exact >= 0)
            self._x_dst, self._x_src = x, exact[x].astype(np.intp)
            self._floats = np.flatnonzero(exact < 0)
            self._xbus = xbus
        else:
            self._checked = exact < 0
            self.uses = list(uses) if uses is not None else [None] * self.n

    def get(self) -> np.ndarray:
        if self.n:
            seq = self._log.seq
            if self._get(*self._args) > 1:
                raise self.call_failed("get", seq)
            if not self.alias:
                self._to_float()
        return self.values

    def set(self) -> None:
        if self.n:
            self.stage()
            self.push()

    def stage(self) -> None:
        """The FMI buffer filled from the float values (and the exact cells)."""
        if self.alias:
            return
        if self._x_dst is None:
            self._to_typed(slice(None))
            return
        if len(self._floats):
            self._to_typed(self._floats)
        self.typed.view(np.uint64)[self._x_dst] = self._xbus[self._x_src]

    def push(self) -> None:
        """The FMI set of the staged buffer."""
        if self.n:
            seq = self._log.seq
            if self._set(*self._args) > 1:
                raise self.call_failed("set", seq)

    def _to_float(self) -> None:
        """values = typed; an Int64/UInt64 beyond 2**53 that something reads as a float64
        is an error naming it (never rounded)."""
        if self.wide:
            j = first_inexact(self.typed, self._checked)
            if j is not None:
                raise self.inexact(j)
        np.copyto(self.values, self.typed, casting="unsafe")  # integers to float never warn

    def _to_typed(self, sel) -> None:
        """typed[sel] = values[sel]; a value the cast would change (a NaN, one numpy warns
        about) is an error naming it."""
        src = self.values[sel]
        try:
            with np.errstate(all="raise"):
                if isinstance(sel, slice):
                    np.copyto(self.typed, src, casting="unsafe")
                else:
                    self.typed[sel] = src
        except FloatingPointError as exc:
            names = [self.names[j] for j in np.arange(self.n)[sel]]
            bad = [n for n, x in zip(names, src) if not np.isfinite(x)] or names
            raise self.fmu.step_error(f"{bad[0]} = {src[names.index(bad[0])]!r} cannot be "
                                      f"passed as {self.spec.dtype} ({exc})", None) from None

    def inexact(self, j: int):
        """The error of output j holding an integer beyond 2**53 that must be read as a float64."""
        read = f"{self.uses[j]} reads it as a float64" if self.uses[j] else "it is read as a float64"
        return self.fmu.step_error(f"{self.names[j]} = {int(self.typed[j])} is beyond 2**53: {read}, "
                                   f"which cannot hold it exactly", None)

    def call_failed(self, what: str, seq: int):
        """The error of a failed get (`what` = "get") or set, quoting what the FMU logged."""
        return self.fmu.step_error(f"{what}{self.spec.label} failed", seq)

    def raw_calls(self, inputs: bool) -> list[RawCall]:
        """The FMI setter (inputs) or getter of this port, with plain addresses."""
        fn = self.spec.set if inputs else self.spec.get
        return [RawCall(self, address(fn), self._args[0], self._args[1], self.n, self.spec.n_values,
                        self.typed, self.values, self.exact)]


def typed_ports(port) -> list[tuple[int, "TypedPort"]]:
    """(offset, port) of each TypedPort in a port, a PortGroup or a wrapper holding one
    (`.port`), in order; a port of another kind (a plain Real port) has none."""
    if isinstance(port, TypedPort):
        return [(0, port)]
    out, offset = [], 0
    for p in getattr(port, "ports", ()):
        inner = getattr(p, "port", p)
        if isinstance(inner, TypedPort):
            out.append((offset, inner))
        offset += p.n
    return out


def carry_exact(port, xbus: np.ndarray, exact: np.ndarray, uses: list[str | None] | None = None,
                inputs: bool = True) -> None:
    """TypedPort.carry_exact on each 64-bit integer port inside `port` (entries of the
    whole port: `exact` and `uses` per variable, in the port's order)."""
    for off, p in typed_ports(port):
        if p.wide:
            p.carry_exact(xbus, exact[off:off + p.n], None if uses is None else uses[off:off + p.n],
                          inputs)


@dataclass
class InputPrep:
    """What happens to gathered input values before they are set: unit conversion and
    connection transformations (y = scale x + shift), rounding, range checks."""

    scale: np.ndarray | None = None
    shift: np.ndarray | None = None
    rounding: list[tuple[str, np.ndarray]] = field(default_factory=list)  # (mode, indices)
    checked: list[tuple[np.ndarray, float, float, list[str]]] = field(default_factory=list)

    def out_of_range(self, vals: np.ndarray) -> str | None:
        """The first prepared input outside its range, in words (None: all in range)."""
        for idx, lo, hi, names in self.checked:
            sel = vals[idx]
            if not (np.all(sel >= lo) and np.all(sel <= hi)):
                bad = int(np.flatnonzero(~((sel >= lo) & (sel <= hi)))[0])
                return f"input {names[bad]} = {float(sel[bad])!r} after rounding is outside its range {lo:g}..{hi:g}"
        return None


class PortGroup:
    """Several typed ports over one float64 `values` array (each port a contiguous slice);
    `get` and `set` call them all, `set` after the input preparation."""

    def __init__(self, fmu, ports: list[TypedPort], values: np.ndarray, prep: InputPrep | None = None,
                 names: list[str] | None = None):
        self.fmu, self.ports, self.values = fmu, ports, values
        self.n = len(values)
        self.prep = prep
        self.names = names or []
        self.labels = [f"{getattr(fmu, 'name', '?')}.{n}" for n in self.names]  # for messages

    def get(self) -> np.ndarray:
        for p in self.ports:
            p.get()
        return self.values

    def set(self) -> None:
        prep, vals = self.prep, self.values
        if prep is not None:
            if prep.scale is not None:
                vals[:] = converted(vals, prep.scale, prep.shift, self.labels, "input")
            for mode, idx in prep.rounding:
                vals[idx] = _ROUND_FN[mode](vals[idx])
            if prep.checked:
                why = prep.out_of_range(vals)
                if why:
                    raise self.fmu.step_error(why, None)
        for p in self.ports:
            p.set()

    def raw_calls(self, inputs: bool) -> list[RawCall]:
        """Each port's raw call, in order (Unsupported when a port has none)."""
        out = []
        for p in self.ports:
            raw_calls = getattr(p, "raw_calls", None)
            if raw_calls is None:
                raise Unsupported(f"{self.fmu.name}: {type(p).__name__.lstrip('_')} ports are not covered")
            out += raw_calls(inputs)
        return out


def bind(dll, name: str, argtypes: list, restype=ctypes.c_int):
    f = getattr(dll, name)
    f.argtypes = argtypes
    f.restype = restype
    return f

