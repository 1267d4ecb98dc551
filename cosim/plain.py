"""A plain fixed-step Gauss-Seidel loop over fmpy FMU2Slave instances.

This is the reference co-simulation of the plant issue: FMUs are stepped in the given
order and each one's inputs are read from the outputs already updated in this step.
Value references are resolved once; the stepping loop does no name lookups.
"""
from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from ctypes import byref

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

_LABELS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


class MessageLog:
    """Keeps an FMU's log messages so that an error can be reported in one line."""

    def __init__(self, keep: int = 50):
        self.messages: list[str] = []
        self.keep = keep
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(self.callbacks))

    def _log(self, env, instance, status, category, message) -> None:
        label = _LABELS[status] if 0 <= status < len(_LABELS) else str(status)
        self.messages.append(f"[{label}] {message.decode(errors='replace')}")
        del self.messages[:-self.keep]

    def last(self) -> str:
        return self.messages[-1] if self.messages else "(the FMU logged no message)"


class FMUError(RuntimeError):
    """An FMU that cannot be loaded, or a variable it does not have."""


@dataclass
class Unit:
    """One loaded, instantiated FMU with its variables resolved by name."""

    name: str
    path: Path
    slave: FMU2Slave
    vrs: dict[str, int]
    types: dict[str, str]
    log: MessageLog
    _unzipped: str

    @classmethod
    def load(cls, path: Path | str, name: str | None = None) -> "Unit":
        path = Path(path)
        if not path.is_file():
            raise FMUError(f"{path}: no such FMU file")
        try:
            md = read_model_description(str(path))
        except Exception as exc:
            raise FMUError(f"{path}: not a readable FMU ({exc})") from None
        if md.coSimulation is None:
            raise FMUError(f"{path}: the FMU offers no Co-Simulation interface")
        unzipped = extract(str(path))
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                          modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=name or md.modelName)
        log = MessageLog()
        slave.instantiate(callbacks=log.callbacks)
        vrs = {v.name: v.valueReference for v in md.modelVariables}
        types = {v.name: v.type for v in md.modelVariables}
        return cls(name or md.modelName, path, slave, vrs, types, log, unzipped)

    def vr(self, var: str) -> int:
        try:
            return self.vrs[var]
        except KeyError:
            raise FMUError(f"{self.path.name}: no variable '{var}'") from None

    def set_start(self, values: dict[str, float]) -> None:
        """Set parameters/start values (before initialisation), Real or Integer."""
        for var, value in values.items():
            if self.types.get(var) == "Integer":
                self.slave.setInteger([self.vr(var)], [int(value)])
            else:
                self.slave.setReal([self.vr(var)], [float(value)])

    def close(self) -> None:
        try:
            self.slave.terminate()
        except Exception:
            pass
        self.slave.freeInstance()
        shutil.rmtree(self._unzipped, ignore_errors=True)


Connection = tuple[str, str, str, str]  # (from unit, output, to unit, input)


def run_coupled(units: Sequence[Unit], connections: Sequence[Connection], stop_time: float,
                step: float, record: Sequence[tuple[str, str]],
                drive: Callable[[float, np.ndarray], dict[tuple[str, str], float]] | None = None,
                start_values: dict[str, dict[str, float]] | None = None) -> dict[str, np.ndarray]:
    """Co-simulate units in the given order with a fixed communication step.

    drive(t, last_recorded_row) returns external inputs {(unit, input): value} for the
    step starting at t (zero-order hold). Returns {"time": ..., "unit.var": ...}.
    """
    by_name = {u.name: u for u in units}
    order = {u.name: i for i, u in enumerate(units)}
    for u in units:
        u.set_start((start_values or {}).get(u.name, {}))
        u.slave.setupExperiment(startTime=0.0)
        u.slave.enterInitializationMode()
    # Resolve every connection to (source slave, source vr, target slave, target vr) once.
    links = [(by_name[a].slave, by_name[a].vr(av), by_name[b].slave, by_name[b].vr(bv), order[b])
             for a, av, b, bv in connections]
    rec = [(by_name[u].slave, by_name[u].vr(v)) for u, v in record]

    def propagate(before: int | None) -> None:
        for src, svr, dst, dvr, dst_pos in links:
            if before is None or dst_pos == before:
                dst.setReal([dvr], src.getReal([svr]))

    # Initial values flow along the connections in order (no algebraic loops expected).
    for u in units:
        propagate(order[u.name])
    for u in units:
        u.slave.exitInitializationMode()

    n = int(round(stop_time / step))
    out = np.empty((n + 1, len(rec)))
    out[0] = [s.getReal([vr])[0] for s, vr in rec]
    ext_cache: dict[tuple[str, str], tuple] = {}
    t = 0.0
    for k in range(n):
        t = k * step
        if drive is not None:
            for key, value in drive(t, out[k]).items():
                if key not in ext_cache:
                    ext_cache[key] = (by_name[key[0]].slave, by_name[key[0]].vr(key[1]))
                s, vr = ext_cache[key]
                s.setReal([vr], [value])
        for i, u in enumerate(units):
            propagate(i)
            u.slave.doStep(currentCommunicationPoint=t, communicationStepSize=step)
        out[k + 1] = [s.getReal([vr])[0] for s, vr in rec]
    result = {"time": np.arange(n + 1) * step}
    for j, (u, v) in enumerate(record):
        result[f"{u}.{v}"] = out[:, j]
    return result
