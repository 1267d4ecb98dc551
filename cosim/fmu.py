"""One FMI 2.0 Co-Simulation FMU, loaded once, with its interface checked by name.

Loading goes through fmpy (model description, extraction, FMU2Slave). The stepping
path uses the raw ctypes entry points with preallocated arrays, so that a step does no
name lookups and no allocations; statuses are checked here instead of in fmpy.
"""
from __future__ import annotations

import ctypes
import hashlib
import math
import shutil
import zipfile
from ctypes import byref, c_double, c_int, c_size_t, c_uint, c_void_p
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

_LABELS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
FMI2_OK, FMI2_WARNING = 0, 1


class FMUError(RuntimeError):
    """An FMU that cannot be loaded or used, or a variable it does not have."""


class FMUStepError(FMUError):
    """An FMU call that failed during the run; the message names FMU, time and cause."""


class MessageLog:
    """Keeps one FMU instance's log messages so that an error can be reported in one line.

    fmpy's logger proxy (needed for the variadic FMI logger) holds a single process-wide
    Python callback, so all instances share one callbacks struct and the messages are
    routed by instance name. Every message gets a sequence number, so that an error
    quotes only what the FMU logged during the failing call; a message under an unknown
    instance name is kept aside rather than dropped.
    """

    _routes: dict[bytes, "MessageLog"] = {}
    _callbacks: fmi2CallbackFunctions | None = None
    _counter = 0
    seq = 0  # sequence number of the last message logged by any instance
    _unrouted: list[tuple[int, str]] = []

    def __init__(self, name: str, keep: int = 50):
        MessageLog._counter += 1
        self.instance_name = f"{name}#{MessageLog._counter}"
        self.messages: list[tuple[int, str]] = []
        self.keep = keep
        MessageLog._routes[self.instance_name.encode()] = self

    @classmethod
    def callbacks(cls) -> fmi2CallbackFunctions:
        if cls._callbacks is None:
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(cls._log)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            addLoggerProxy(byref(cb))
            cls._callbacks = cb
        return cls._callbacks

    @classmethod
    def _log(cls, env, instance, status, category, message) -> None:
        label = _LABELS[status] if 0 <= status < len(_LABELS) else str(status)
        cls.seq += 1
        entry = (cls.seq, f"[{label}] {message.decode(errors='replace')}")
        target = cls._routes.get(instance)
        box, keep = (target.messages, target.keep) if target is not None else (cls._unrouted, 50)
        box.append(entry)
        del box[:-keep]

    def last(self, since: int = 0) -> str:
        """The last message logged after sequence number `since` (this instance's first)."""
        for box in (self.messages, MessageLog._unrouted):
            if box and box[-1][0] > since:
                return box[-1][1]
        return "(the FMU logged no message)"

    def release(self) -> None:
        MessageLog._routes.pop(self.instance_name.encode(), None)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


INT32 = (-2**31, 2**31 - 1)


def _typed(v: "VarInfo", value) -> tuple[str, object] | str:
    """(setter kind, value) for a start value of variable v, or why it does not fit."""
    if v.type in ("Integer", "Enumeration"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                (isinstance(value, float) and not value.is_integer()):
            return f"{v.type} variable needs a whole number"
        if not INT32[0] <= value <= INT32[1]:
            return f"out of the Integer range {INT32[0]}..{INT32[1]}"
        return v.type, int(value)
    if v.type == "Boolean":
        return ("Boolean", value) if isinstance(value, bool) else "Boolean variable needs true or false"
    if v.type == "String":
        return ("String", value) if isinstance(value, str) else "String variable needs text"
    if isinstance(value, str):  # YAML 1.1 reads 1.0e7 (no exponent sign) as text
        try:
            value = float(value)
        except ValueError:
            return f"{v.type} variable needs a number"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{v.type} variable needs a number"
    if not math.isfinite(value):
        return f"{v.type} variable needs a finite number"
    return "Real", float(value)


@dataclass(frozen=True)
class VarInfo:
    name: str
    vr: int
    type: str
    causality: str
    variability: str
    unit: str | None


class FMUInstance:
    """A loaded and instantiated FMU; `name` is the instance name used in messages."""

    def __init__(self, path: Path | str, name: str | None = None):
        path = Path(path)
        if not path.is_file():
            raise FMUError(f"{path}: no such FMU file")
        if not zipfile.is_zipfile(path):
            raise FMUError(f"{path}: not an FMU (the file is not a zip archive)")
        try:  # the kind first, so that a non-CS FMU is named as such...
            md = read_model_description(str(path), validate=False)
        except Exception as exc:
            raise FMUError(f"{path}: unreadable modelDescription.xml ({exc})".splitlines()[0]) from None
        if md.fmiVersion != "2.0":
            raise FMUError(f"{path}: FMI {md.fmiVersion} FMU; the master needs FMI 2.0")
        if md.coSimulation is None:
            raise FMUError(f"{path}: the FMU offers no Co-Simulation interface (Model Exchange only)")
        try:  # ...then the full validation
            md = read_model_description(str(path))
        except Exception as exc:
            raise FMUError(f"{path}: invalid modelDescription.xml ({exc})".splitlines()[0]) from None
        self.path = path
        self.name = name or md.modelName
        self.description = md
        self.sha256 = sha256(path)
        self.variables = {v.name: VarInfo(v.name, v.valueReference, v.type, v.causality,
                                          v.variability, v.unit or (v.declaredType.unit
                                                                    if v.declaredType else None))
                          for v in md.modelVariables}
        self._unzipped = extract(str(path))
        try:
            self.log = MessageLog(self.name)
            self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipped,
                                   modelIdentifier=md.coSimulation.modelIdentifier,
                                   instanceName=self.log.instance_name)
            self.slave.instantiate(callbacks=MessageLog.callbacks())
        except Exception as exc:
            shutil.rmtree(self._unzipped, ignore_errors=True)
            said = self.log.last() if hasattr(self, "log") else ""
            said = "" if said.startswith("(the FMU logged no") else f"; the FMU logged: {said}"
            raise FMUError(f"{path}: cannot load the FMU's binary ({exc}){said}"
                           .splitlines()[0]) from None
        dll = self.slave.dll
        self._comp = self.slave.component
        self._set_real = dll.fmi2SetReal
        self._get_real = dll.fmi2GetReal
        self._do_step = dll.fmi2DoStep
        for f in (self._set_real, self._get_real):
            f.argtypes = [c_void_p, ctypes.POINTER(c_uint), c_size_t, ctypes.POINTER(c_double)]
            f.restype = c_int
        self._do_step.argtypes = [c_void_p, c_double, c_double, c_int]
        self._do_step.restype = c_int
        self._closed = False

    # -- interface ---------------------------------------------------------------
    def var(self, name: str) -> VarInfo:
        try:
            return self.variables[name]
        except KeyError:
            raise FMUError(f"{self.name} ({self.path.name}): no variable '{name}'") from None

    def require(self, name: str, causality: set[str], unit: str | None = None,
                type_: str = "Real") -> VarInfo:
        """Check one connected variable; raise a one-line FMUError naming what is wrong."""
        v = self.var(name)
        where = f"{self.name} ({self.path.name}): variable '{name}'"
        if v.causality not in causality:
            raise FMUError(f"{where} has causality '{v.causality}', expected {' or '.join(sorted(causality))}")
        if v.type != type_:
            raise FMUError(f"{where} is {v.type}, expected {type_}")
        if unit is not None and (v.unit or "") != unit:
            raise FMUError(f"{where} has unit '{v.unit or ''}', expected '{unit}'")
        return v

    # -- set-up (fmpy's checked calls; not in the hot path) ----------------------
    def set_start(self, values: dict[str, float | int | bool | str]) -> None:
        """Parameters and start values, before initialisation, checked against the
        declared type: 2.7 is no Integer, true no Real, and nothing is rounded."""
        for name, value in values.items():
            v = self.var(name)
            seq = MessageLog.seq
            if v.causality not in ("parameter", "input") and v.variability == "constant":
                raise FMUError(f"{self.name}: '{name}' is a constant and cannot be set")
            checked = _typed(v, value)
            if isinstance(checked, str):
                raise FMUError(f"{self.name} ({self.path.name}): parameter '{name}' = {value!r}: "
                               f"{checked}")
            kind, value = checked
            try:
                {"Integer": self.slave.setInteger, "Enumeration": self.slave.setInteger,
                 "Boolean": self.slave.setBoolean, "String": self.slave.setString,
                 "Real": self.slave.setReal}[kind]([v.vr], [value])
            except Exception:
                raise FMUError(f"{self.name}: cannot set '{name}' = {value}: {self.log.last(seq)}") from None

    def initialise(self, start_time: float = 0.0) -> None:
        seq = MessageLog.seq
        try:
            self.slave.setupExperiment(startTime=start_time)
            self.slave.enterInitializationMode()
        except Exception:
            raise FMUError(f"{self.name}: initialisation failed: {self.log.last(seq)}") from None

    def exit_initialisation(self) -> None:
        seq = MessageLog.seq
        try:
            self.slave.exitInitializationMode()
        except Exception:
            raise FMUError(f"{self.name}: initialisation failed: {self.log.last(seq)}") from None

    # -- hot path ----------------------------------------------------------------
    def real_port(self, names: list[str], buffer: np.ndarray | None = None) -> "RealPort":
        return RealPort(self, [self.var(n).vr for n in names], buffer)

    def do_step(self, t: float, h: float) -> None:
        seq = MessageLog.seq
        status = self._do_step(self._comp, t, h, 1)
        if status > FMI2_WARNING:
            label = _LABELS[status] if 0 <= status < len(_LABELS) else str(status)
            raise FMUStepError(f"{self.name}: doStep at t={t:.9g} s returned {label}: "
                               f"{self.log.last(seq)}")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.slave.terminate()
        except Exception:
            pass
        try:
            self.slave.freeInstance()
        finally:
            self.log.release()
            shutil.rmtree(self._unzipped, ignore_errors=True)


class RealPort:
    """A fixed list of Real value references and the float64 values they exchange.

    `values` is a numpy array that the FMI call reads or writes directly; pass `buffer`
    (a contiguous float64 slice) to make it alias memory of the caller's, e.g. a bus.
    """

    def __init__(self, fmu: FMUInstance, vrs: list[int], buffer: np.ndarray | None = None):
        self.fmu = fmu
        self.n = len(vrs)
        self.vrs = (c_uint * max(self.n, 1))(*vrs)
        if buffer is None:
            buffer = np.zeros(max(self.n, 1))
        if buffer.dtype != np.float64 or not buffer.flags.c_contiguous or len(buffer) < self.n:
            raise ValueError("RealPort buffer must be a contiguous float64 array of its size")
        self._owner = buffer  # keeps the memory alive
        self.buf = buffer.ctypes.data_as(ctypes.POINTER(c_double))
        self.values = buffer[: self.n]

    def get(self) -> np.ndarray:
        if self.n:
            seq = MessageLog.seq
            status = self.fmu._get_real(self.fmu._comp, self.vrs, self.n, self.buf)
            if status > FMI2_WARNING:
                raise FMUStepError(f"{self.fmu.name}: getReal failed: {self.fmu.log.last(seq)}")
        return self.values

    def set(self) -> None:
        if self.n:
            seq = MessageLog.seq
            status = self.fmu._set_real(self.fmu._comp, self.vrs, self.n, self.buf)
            if status > FMI2_WARNING:
                raise FMUStepError(f"{self.fmu.name}: setReal failed: {self.fmu.log.last(seq)}")
