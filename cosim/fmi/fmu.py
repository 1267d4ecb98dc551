"""One FMU, loaded once, with its interface checked by name; `load_fmu` picks the kind.

`FMUInstance` is an FMI 2.0 Co-Simulation FMU. Loading goes through fmpy (model
description, extraction, FMU2Slave). The stepping path uses the raw ctypes entry points
with preallocated arrays, so that a step does no name lookups and no allocations;
statuses are checked here instead of in fmpy. FMI 3.0 Co-Simulation lives in
`icpwb.cosim.fmi.fmi3`, Model Exchange (FMI 2.0 and 3.0, integrated by the master) in `icpwb.cosim.fmi.me`;
all offer the same interface (`var`, `require`, `set_start`, `initialise`,
`exit_initialisation`, `port`, `do_step`, `close`), and `kernel_entry_points()`: the raw
FMI entry points a compiled stepper calls instead of `do_step` (their ports give theirs
through `raw_calls()`). Variable types on the bus are in `icpwb.cosim.fmi.types`, units in
`icpwb.cosim.fmi.units`.
"""
from __future__ import annotations

import ctypes
import hashlib
import shutil
import zipfile
from ctypes import byref, c_double, c_int, c_size_t, c_uint, c_void_p
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from icpwb.errors import FMUError, did_you_mean  # noqa: F401 (re-exported)
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2LastSuccessfulTime,
                       fmi2Terminated)
from fmpy.logging import addLoggerProxy

from . import types as fmi_types
from .archive import check_archive
from .types import REAL, EntryPoints, PortGroup, PortSpec, RawCall, TypedPort, address, check_value
from .units import UnitDef, fmu_units

_LABELS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


def status_label(status: int) -> str:
    """An FMI status by name (FMI 2 and 3 number them alike up to FATAL)."""
    return _LABELS[status] if 0 <= status < len(_LABELS) else str(status)
FMI2_OK, FMI2_WARNING, FMI2_DISCARD = 0, 1, 2


class FMUStepError(FMUError):
    """An FMU call that failed during the run; the message names FMU, time and cause."""


class FMUTerminated(FMUStepError):
    """An FMU asked to end the simulation (FMI 2 CS: doStep returned fmi2Discard and
    fmi2Terminated is true; FMI 3 CS: terminateSimulation; Model Exchange: the event
    update's terminateSimulation). Not a failure: the run ends there, complete.
    `unit`: the instance name; `time`: the time the FMU reached."""

    def __init__(self, unit: str, time: float, said: str = ""):
        self.unit, self.time = unit, float(time)
        super().__init__(f"{unit}: the FMU asks to terminate the simulation at t={time:.9g} s"
                         + (f": {said}" if said and not said.startswith("(the FMU logged no") else ""))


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
    # `seq` where compiled code can read it while it calls the FMUs (icpwb.cosim.step.ckernel)
    seq_cell = ctypes.c_int64(0)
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
        cls._store(cls._routes.get(instance), status, message)

    @classmethod
    def _store(cls, target: "MessageLog | None", status: int, message) -> None:
        label = status_label(status)
        cls.seq += 1
        MessageLog.seq_cell.value = cls.seq
        text = message.decode(errors="replace") if isinstance(message, bytes) else str(message)
        entry = (cls.seq, f"[{label}] {text}")
        box, keep = (target.messages, target.keep) if target is not None else (cls._unrouted, 50)
        box.append(entry)
        del box[:-keep]

    def add(self, status: int, message) -> None:
        """A message this instance logged (FMI 3 loggers are per instance)."""
        MessageLog._store(self, status, message)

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


@dataclass(frozen=True)
class VarInfo:
    name: str
    vr: int
    type: str  # as the model description says: Real, Integer, ... (FMI 2); Float64, Int8, ... (FMI 3)
    causality: str
    variability: str
    unit: str | None
    declared: str | None = None  # the declared type's name (Enumerations)
    items: tuple[tuple[str, int], ...] = ()  # Enumeration items (name, value)
    shape: tuple[int, ...] | None = None  # FMI 3 arrays
    fmi3: bool = False
    initial: str | None = None
    start: str | None = None
    description: str | None = None

    @property
    def kind(self) -> str:
        return fmi_types.kind(self.type)


def var_infos(md) -> dict[str, VarInfo]:
    fmi3 = md.fmiVersion.startswith("3.")
    out = {}
    for v in md.modelVariables:
        dt = v.declaredType
        items = tuple((it.name, int(it.value)) for it in (dt.items if dt is not None else []))
        shape = tuple(int(d.start) if d.start is not None else -1 for d in v.dimensions) \
            if v.dimensions else None
        out[v.name] = VarInfo(v.name, v.valueReference, v.type, v.causality, v.variability,
                              v.unit or (dt.unit if dt is not None else None),
                              dt.name if dt is not None else None, items, shape, fmi3,
                              v.initial, v.start, v.description)
    return out


_LINGERING: list[str] = []
_POOLS_STARTED: set[int] = set()  # the pids whose BLAS pools are running


def start_blas_pools() -> None:
    """Start numpy's and (when loaded) scipy's BLAS thread pools in this process, once.
    After a fork they start only at the first large product, which in a run comes after
    the FMUs load (the GP's first fit): counted against an FMU's baseline they would read
    as threads the FMU left running."""
    import os
    import sys

    if os.getpid() in _POOLS_STARTED:
        return
    _POOLS_STARTED.add(os.getpid())
    a = np.ones((256, 256))  # above the size at which OpenBLAS uses its threads
    a @ a
    if "scipy.linalg" in sys.modules:  # scipy's own BLAS; never imported only for this
        sys.modules["scipy.linalg"].blas.dgemm(1.0, a, a)


def native_threads() -> int:
    """Threads of this process that Python did not start (numpy's BLAS pool, an FMU's)."""
    import os
    import threading

    try:
        return len(os.listdir("/proc/self/task")) - threading.active_count()
    except OSError:  # no procfs: nothing can be told
        return 0


def lingering_threads() -> list[str]:
    """The messages of FMUs freed with threads still running since the last call."""
    out = list(_LINGERING)
    _LINGERING.clear()
    return out


class FMUBase:
    """What every kind of FMU instance shares: its variables, units and messages."""

    name: str
    path: Path
    description: object
    variables: dict[str, VarInfo]
    log: "MessageLog"
    fmi_version = "2.0"
    interface = "CoSimulation"
    fixed_step: float | None = None  # a communication step must be a multiple of this

    @property
    def label(self) -> str:
        return f"FMI {self.fmi_version} {'CS' if self.interface == 'CoSimulation' else 'ME'}"

    def _load_description(self, md) -> None:
        self.description = md
        self.variables = var_infos(md)
        self.units = fmu_units(md)

    def unit_def(self, name: str) -> UnitDef | None:
        """The definition of variable `name`'s unit (None: it declares no unit)."""
        u = self.var(name).unit
        if not u:
            return None
        return self.units.get(u) or UnitDef(u, None)

    def _extract(self, path: Path) -> str:
        """The FMU unzipped into a fresh temporary folder by fmpy, after its archive
        passed the size limits (check_archive: a one-line FMUError naming the limit)."""
        checked_archive(path)
        start_blas_pools()
        self._native0 = native_threads()
        return extract(str(path))

    def _free(self, fmu) -> None:
        """Terminate and free the instance (a failing terminate is no reason to leak), then
        drop its log route and its unzipped folder. The library is unloaded unless the
        process has more native threads than before the FMU was loaded: a thread an FMU
        left running would crash the process running the unloaded code, so the library
        stays mapped until the process ends and `lingering_threads()` says so."""
        try:
            fmu.terminate()
        except Exception:
            pass
        try:
            free_instance = getattr(fmu, "fmi2FreeInstance", None) or getattr(fmu, "fmi3FreeInstance", None)
            if free_instance is None:  # not an fmpy FMI 2/3 object: its own way
                fmu.freeInstance()
                return
            free_instance(fmu.component)
            extra = native_threads() - getattr(self, "_native0", native_threads())
            if extra > 0:
                _LINGERING.append(f"{self.name}: {extra} thread(s) not started by the workbench (an "
                                  f"FMU's) still run after its fmiFreeInstance; its library stays "
                                  f"loaded until the run process ends")
            else:
                fmu.freeLibrary()
        finally:
            self.log.release()
            shutil.rmtree(self._unzipped, ignore_errors=True)

    def var(self, name: str) -> VarInfo:
        try:
            return self.variables[name]
        except KeyError:
            raise FMUError(f"{self.name} ({self.path.name}): no variable '{name}'"
                           f"{did_you_mean(name, self.variables)}") from None

    def where(self, name: str) -> str:
        return f"{self.name} ({self.path.name}): variable '{name}'"

    def require(self, name: str, causality: set[str], unit: str | None = None,
                type_: str | None = "Real") -> VarInfo:
        """Check one connected variable; raise a one-line FMUError naming what is wrong.
        type_: the kind it must be (Real, Integer, ...), or None for any kind the bus carries."""
        v = self.var(name)
        where = self.where(name)
        if v.causality not in causality:
            raise FMUError(f"{where} has causality '{v.causality}', expected {' or '.join(sorted(causality))}")
        if type_ is None:
            why = fmi_types.on_bus(v)
            if why:
                raise FMUError(f"{where} is {v.type}: {why}")
        elif v.type != type_ and v.kind != type_:
            raise FMUError(f"{where} is {v.type}, expected {type_}")
        if unit is not None and (v.unit or "") != unit:
            raise FMUError(f"{where} has unit '{v.unit or ''}', expected '{unit}'")
        return v

    def step_error(self, what: str, seq: int | None) -> "FMUStepError":
        said = self.log.last(seq) if seq is not None else ""
        return FMUStepError(f"{self.name}: {what}" + (f": {said}" if said else ""))

    # The failures of the stepping calls, worded once: the Python loop raises them, and
    # icpwb.cosim.step.ckernel decodes the compiled loop's failures into the same errors.
    def step_failed(self, t: float, status: int, seq: int) -> "FMUStepError":
        """doStep at t returned `status` (worse than a warning)."""
        return FMUStepError(f"{self.name}: doStep at t={t:.9g} s returned {status_label(status)}: "
                            f"{self.log.last(seq)}")

    def real_call_failed(self, what: str, seq: int) -> "FMUStepError":
        """getReal / setReal of a plain Real port failed."""
        return FMUStepError(f"{self.name}: {what}Real failed: {self.log.last(seq)}")

    def port_specs(self) -> dict[str, PortSpec]:
        raise NotImplementedError

    def kernel_entry_points(self) -> EntryPoints:
        """The raw entry points a compiled stepper calls to step this instance. An instance
        whose `do_step` is replaced (a wrapper, a fault injected by a test) is stepped
        through a callback to it."""
        if "do_step" in vars(self):
            return EntryPoints("callback", address(self._comp), reason="do_step is replaced on the instance")
        return self._entry_points()

    def _entry_points(self) -> EntryPoints:
        return EntryPoints("callback", address(self._comp),
                           reason=f"{type(self).__name__} has no raw step for the compiled stepper")

    def port_key(self, v: VarInfo) -> str:
        """Which getter/setter carries variable v (outputs of one key are contiguous)."""
        return "Real" if v.kind == REAL and v.type in ("Real", "Float64") else v.type

    def port(self, names: list[str], values: np.ndarray | None = None, prep=None,
             typed: np.ndarray | None = None):
        """A port over `names` (grouped by port_key, Reals first); `values` (float64)
        aliases the caller's memory, `typed` (uint64 cells parallel to `values`, the
        master's xbus) holds the FMI buffers of 64-bit integer ports. Plain Real FMI 2
        ports are the fast RealPort."""
        if values is None:
            values = np.zeros(max(len(names), 1))
        specs = self.port_specs()
        keys = [self.port_key(self.var(n)) for n in names]
        if prep is None and all(k == "Real" for k in keys) and isinstance(self, FMUInstance):
            return RealPort(self, [self.var(n).vr for n in names], values)
        ports, start = [], 0
        while start < len(names):
            end = start
            while end < len(names) and keys[end] == keys[start]:
                end += 1
            if keys[start] in keys[:start]:
                raise ValueError(f"port variables of {keys[start]} are not contiguous: {names}")
            ports.append(TypedPort(self, specs[keys[start]], [self.var(n).vr for n in names[start:end]],
                                   values[start:end], names[start:end],
                                   None if typed is None else typed[start:end]))
            start = end
        if len(ports) == 1 and prep is None and type(self).port is FMUBase.port:
            return ports[0]  # one call: no group around it
        return PortGroup(self, ports, values[: len(names)], prep, names)

    def real_port(self, names: list[str], buffer: np.ndarray | None = None):
        return self.port(names, buffer)

    # Start values follow the calling sequence of fmpy and libcosim: instantiate,
    # setupExperiment (FMI 2), set start values and parameters, enterInitializationMode.
    # Some FMUs (20-sim's) reset their parameters in fmi2SetupExperiment, so values set
    # before it would be lost. `set_start` checks the values at once and keeps them;
    # `initialise` sets them after setupExperiment (or at once when already set up).
    _pending_start: dict | None = None
    _set_up = False

    def _setters(self) -> dict:
        """FMI type or kind -> fmpy setter(vrs, values)."""
        raise NotImplementedError

    def set_start(self, values: dict[str, float | int | bool | str]) -> None:
        """Parameters and start values, checked against the declared type (2.7 is no
        Integer, true no Real, nothing is rounded); set by `initialise`, right after
        setupExperiment, or at once once the FMU is set up."""
        checked = {name: self._check_start(name, value) for name, value in values.items()}
        if self._set_up:
            self._apply_start(checked)
        else:
            self._pending_start = {**(self._pending_start or {}), **checked}

    def _check_start(self, name: str, value) -> tuple[VarInfo, object]:
        v = self.var(name)
        if v.causality not in ("parameter", "input", "structuralParameter") and v.variability == "constant":
            raise FMUError(f"{self.name}: '{name}' is a constant and cannot be set")
        if v.shape:
            raise FMUError(f"{self.where(name)} is an array: array variables are not supported")
        checked = check_value(v, value)
        if isinstance(checked, str):
            raise FMUError(f"{self.name} ({self.path.name}): parameter '{name}' = {value!r}: {checked}")
        kind, value = checked
        setters = self._setters()
        if (setters.get(v.type) or setters.get(kind)) is None:
            raise FMUError(f"{self.where(name)} is {v.type}: it cannot be set")
        return v, value

    def _apply_start(self, checked: dict | None = None) -> None:
        """Set the checked start values (default: those kept by `set_start`)."""
        if checked is None:
            checked, self._pending_start = self._pending_start or {}, None
        self._set_up = True
        setters = self._setters()
        for name, (v, value) in checked.items():
            seq = MessageLog.seq
            try:
                (setters.get(v.type) or setters.get(v.kind))([v.vr], [value])
            except Exception:
                raise FMUError(f"{self.name}: cannot set '{name}' = {value}: {self.log.last(seq)}") from None


def checked_archive(path: Path) -> None:
    """A one-line FMUError naming the limit when the FMU's archive breaks one
    (icpwb.cosim.fmi.archive: unpacked size, members, compression ratio, member names)."""
    try:
        check_archive(path, "FMU")
    except ValueError as exc:
        raise FMUError(str(exc)) from None


SUPPORTED_FMI = ("2.0", "3.0")
_FMI2_TYPES = {"Real", "Integer", "Boolean", "String", "Enumeration"}


def version_problem(version: str) -> str | None:
    """Why the master cannot run an FMU of this fmiVersion (None: it can)."""
    if version in SUPPORTED_FMI:
        return None
    return f"FMI {version or '(no fmiVersion)'} FMU; the master runs FMI 2.0 and 3.0 FMUs"


def reference_problem(xml: bytes) -> str | None:
    """A dangling reference in a model description that fmpy would stumble over with an
    IndexError or a KeyError: a ModelStructure entry (or its dependencies) naming a
    variable that does not exist, an FMI 2 variable without a type element."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(xml)
    except ET.ParseError:
        return None  # fmpy's parser words it
    version = root.get("fmiVersion", "")
    mv, ms = root.find("ModelVariables"), root.find("ModelStructure")
    entries = list(ms.iter()) if ms is not None else []
    if version.startswith("2."):
        svs = mv.findall("ScalarVariable") if mv is not None else []
        for i, sv in enumerate(svs, 1):
            if not any(c.tag in _FMI2_TYPES for c in sv):
                return (f"variable {i} '{sv.get('name')}' has no type element "
                        f"(Real, Integer, Boolean, String or Enumeration)")
        for el in entries:
            if el.tag != "Unknown":
                continue
            for ref in [el.get("index") or "", *(el.get("dependencies") or "").split()]:
                if not ref.isdigit() or not 1 <= int(ref) <= len(svs):
                    return (f"ModelStructure: an Unknown (index {el.get('index')}) refers to variable "
                            f"{ref or '(none)'}, but ModelVariables has {len(svs)}")
    elif version.startswith("3."):
        vrs = {c.get("valueReference") for c in mv} if mv is not None else set()
        for el in entries[1:]:
            for ref in [el.get("valueReference") or "", *(el.get("dependencies") or "").split()]:
                if ref not in vrs:
                    return (f"ModelStructure: {el.tag} (valueReference {el.get('valueReference')}) "
                            f"refers to value reference {ref or '(none)'}, which no variable has")
    return None


def read_description(path: Path):
    """The validated model description of an FMU file; one-line FMUErrors otherwise.
    The one validator of the master: `run` (load_fmu) and `fmu check` both use it."""
    path = Path(path)
    if not path.is_file():
        raise FMUError(f"{path}: no such FMU file")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{path}: not an FMU (the file is not a zip archive)")
    checked_archive(path)  # before fmpy unpacks even its modelDescription.xml
    try:
        with zipfile.ZipFile(path) as z:
            xml = z.read("modelDescription.xml")
    except KeyError:
        raise FMUError(f"{path}: not an FMU (the archive has no modelDescription.xml)") from None
    except Exception as exc:
        raise FMUError(f"{path}: unreadable archive ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    why = reference_problem(xml)
    if why:
        raise FMUError(f"{path}: invalid modelDescription.xml ({why})")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:
        raise FMUError(f"{path}: unreadable modelDescription.xml ({exc})".splitlines()[0]) from None
    why = version_problem(md.fmiVersion)
    if why:
        raise FMUError(f"{path}: {why}")
    try:
        return read_model_description(str(path))
    except Exception as exc:
        kind = "" if md.coSimulation is not None else \
            "the FMU offers no Co-Simulation interface, and its Model Exchange description is "
        lines = [ln.strip(" -") for ln in str(exc).splitlines() if ln.strip(" -")]
        detail = lines[1] if len(lines) > 1 and lines[0].endswith(":") else (lines[0] if lines else "")
        raise FMUError(f"{path}: {kind}invalid modelDescription.xml ({detail})") from None


class Described(FMUBase):
    """An FMU known by its model description alone (nothing extracted or instantiated):
    what a scenario's references are checked against before a run starts."""

    def __init__(self, path: Path, name: str, md, interface: str):
        self.path, self.name = Path(path), name
        self._load_description(md)
        self.fmi_version = "3.0" if md.fmiVersion.startswith("3.") else "2.0"
        self.interface = interface
        cs = md.coSimulation
        if interface == "CoSimulation" and self.fmi_version == "3.0" and cs.fixedInternalStepSize:
            self.fixed_step = float(cs.fixedInternalStepSize)


class FMUInstance(FMUBase):
    """A loaded and instantiated FMI 2.0 Co-Simulation FMU; `name` is the instance name
    used in messages."""

    def __init__(self, path: Path | str, name: str | None = None, md=None):
        """`md`: the validated model description, when the caller has read it already."""
        path = Path(path)
        if md is None:
            if not path.is_file():
                raise FMUError(f"{path}: no such FMU file")
            if not zipfile.is_zipfile(path):
                raise FMUError(f"{path}: not an FMU (the file is not a zip archive)")
            try:  # the kind first, so that a non-CS FMU is named as such...
                md = read_model_description(str(path), validate=False)
            except Exception as exc:
                raise FMUError(f"{path}: unreadable modelDescription.xml ({exc})".splitlines()[0]) from None
            if md.fmiVersion != "2.0":
                raise FMUError(f"{path}: FMI {md.fmiVersion} FMU; this class runs FMI 2.0 Co-Simulation "
                               f"(icpwb.cosim.fmi.load.load_fmu picks the right one)")
            if md.coSimulation is None:
                raise FMUError(f"{path}: the FMU offers no Co-Simulation interface (Model Exchange only)")
            try:  # ...then the full validation
                md = read_model_description(str(path))
            except Exception as exc:
                raise FMUError(f"{path}: invalid modelDescription.xml ({exc})".splitlines()[0]) from None
        self.path = path
        self.name = name or md.modelName
        self._load_description(md)
        self.sha256 = sha256(path)
        self._unzipped = self._extract(path)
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
        self._specs = None
        self._closed = False

    # -- set-up (fmpy's checked calls; not in the hot path) ----------------------
    def _setters(self) -> dict:
        sl = self.slave
        return {"Integer": sl.setInteger, "Enumeration": sl.setInteger, "Boolean": sl.setBoolean,
                "String": sl.setString, "Real": sl.setReal}

    def port_specs(self) -> dict[str, PortSpec]:
        if self._specs is None:
            dll, vp, sz, P, cu = self.slave.dll, c_void_p, c_size_t, ctypes.POINTER, c_uint
            specs = {}
            for key, fn, ct, dt in (("Real", "Real", c_double, "f8"), ("Integer", "Integer", c_int, "i4"),
                                    ("Enumeration", "Integer", c_int, "i4"),
                                    ("Boolean", "Boolean", c_int, "i4")):
                g = fmi_types.bind(dll, f"fmi2Get{fn}", [vp, P(cu), sz, P(ct)])
                st = fmi_types.bind(dll, f"fmi2Set{fn}", [vp, P(cu), sz, P(ct)])
                specs[key] = PortSpec(g, st, ct, dt, False, label=fn)
            self._specs = specs
        return self._specs

    def port_key(self, v: VarInfo) -> str:
        return "Integer" if v.type == "Enumeration" else v.type

    def initialise(self, start_time: float = 0.0) -> None:
        seq = MessageLog.seq
        try:
            self.slave.setupExperiment(startTime=start_time)
        except Exception:
            raise FMUError(f"{self.name}: initialisation failed: {self.log.last(seq)}") from None
        self._apply_start()
        seq = MessageLog.seq
        try:
            self.slave.enterInitializationMode()
        except Exception:
            raise FMUError(f"{self.name}: initialisation failed: {self.log.last(seq)}") from None

    def exit_initialisation(self) -> None:
        seq = MessageLog.seq
        try:
            self.slave.exitInitializationMode()
        except Exception:
            raise FMUError(f"{self.name}: initialisation failed: {self.log.last(seq)}") from None

    def _entry_points(self) -> EntryPoints:
        return EntryPoints("fmi2_cs", address(self._comp), do_step=address(self._do_step))

    # -- hot path ----------------------------------------------------------------
    def do_step(self, t: float, h: float) -> None:
        seq = MessageLog.seq
        status = self._do_step(self._comp, t, h, 1)
        if status > FMI2_WARNING:
            raise self.step_failed(t, status, seq)

    def step_failed(self, t: float, status: int, seq: int) -> FMUStepError:
        """doStep at t returned `status`: fmi2Discard with fmi2Terminated true is the
        FMU's request to end the simulation (FMUTerminated at fmi2LastSuccessfulTime)."""
        failed = super().step_failed(t, status, seq)  # worded before the queries below log
        said = self.log.last(seq)
        if status == FMI2_DISCARD:
            try:
                terminated = bool(self.slave.getBooleanStatus(fmi2Terminated))
            except Exception:
                terminated = False  # an FMU that cannot say: a plain discard
            if terminated:
                try:
                    reached = float(self.slave.getRealStatus(fmi2LastSuccessfulTime))
                except Exception:
                    reached = t
                return FMUTerminated(self.name, reached, said)
        return failed

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._free(self.slave)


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

    prep = None  # no input preparation: a plain copy

    def get(self) -> np.ndarray:
        if self.n:
            seq = MessageLog.seq
            status = self.fmu._get_real(self.fmu._comp, self.vrs, self.n, self.buf)
            if status > FMI2_WARNING:
                raise self.call_failed("get", seq)
        return self.values

    def set(self) -> None:
        if self.n:
            seq = MessageLog.seq
            status = self.fmu._set_real(self.fmu._comp, self.vrs, self.n, self.buf)
            if status > FMI2_WARNING:
                raise self.call_failed("set", seq)

    def call_failed(self, what: str, seq: int) -> FMUStepError:
        """The error of a failed get (`what` = "get") or set, quoting what the FMU logged."""
        return self.fmu.real_call_failed(what, seq)

    def raw_calls(self, inputs: bool) -> list[RawCall]:
        """fmi2SetReal (inputs) or fmi2GetReal over this port, with plain addresses."""
        fn = self.fmu._set_real if inputs else self.fmu._get_real
        return [RawCall(self, address(fn), address(self.fmu._comp), ctypes.addressof(self.vrs), self.n,
                        False, self.values, self.values)]
