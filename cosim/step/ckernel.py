"""The compiled stepper: the communication steps between two Python events, in C.

`CompiledStepper` hands c/kernel.c each FMU's raw FMI entry points (from its public
`kernel_entry_points()` and its ports' `raw_calls()`), the bus, the input signals, the
heartbeat and the trace stream's row block; `run(k0, k1)` then runs steps k0..k1-1 in
one ctypes call. The kernel does the same float operations in the same order as
`icpwb.cosim.step.stepper.PythonStepper` (compiled with -ffp-contract=off), so both give
bit-identical traces; on a failure it reports the FMU, the call, the FMI status and the
log sequence number before the call, and the error raised here is the Python stepper's.

An instance whose step the kernel does not do itself (entry point kind `callback`: Model
Exchange with CVode or with events, a replaced do_step) is stepped by a ctypes callback
to its `do_step` between the kernel's set and get calls; an ME instance integrated by
CVode gets the kernel's compiled right-hand side and root functions (cvode_rhs,
cvode_roots), so CVode calls no Python between two communication points.

The kernel is compiled with gcc at first use into a cache directory (ICPWB_KERNEL_CACHE,
default ~/.cache/icpwb/ckernel), keyed by the source, the flags and the compiler, and
loaded from there only when the directory and the .so belong to this user and no one else
may write them; else it is built into a private temporary directory. Before
the first call its layout (kernel_layout(): struct sizes, field offsets, enum values) is
compared with the ctypes structures and enum tables below; a kernel that differs is
refused with a line naming the first difference. It is called through ctypes.CDLL, which
releases the GIL: the FMUs' logger callbacks (fmpy's ctypes callbacks) and the step
callbacks take it back while they run.

64-bit integer ports take part: the kernel copies their exact xbus cells into the FMI
buffers of inputs, checks outputs against 2**53 only where something reads them as a
float64, and writes recorded 64-bit channels' 8 bytes into the trace rows, as the Python
stepper does (icpwb.cosim.fmi.types.TypedPort).

Not covered (`Unsupported`, the reason recorded; the master then runs the Python
stepper): discrete inputs of a Model Exchange FMU, a port without raw calls, a trace
stream without a row block, no C compiler.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from ctypes import CFUNCTYPE, POINTER, Structure, c_char_p, c_double, c_int, c_int32, c_int64, c_void_p
from pathlib import Path

import numpy as np

from icpwb.cosim.fmi.fmu import FMUError, FMUStepError, MessageLog
from icpwb.cosim.fmi.types import RawCall, Unsupported, address, converted

from . import stepper as _hb
from .stepper import TraceRows

SOURCE = Path(__file__).parent / "c" / "kernel.c"
# -ffp-contract=off: no fused multiply-add, so x * a + b rounds twice as numpy does.
CFLAGS = ["-O2", "-std=c11", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math"]

# The kernel's enums (kernel.c's STATUS_ENUM, KIND_ENUM, TYPE_ENUM, ROUND_ENUM, HB_ENUM).
STATUS = {"K_OK": 0, "K_BLOCK_FULL": 1, "K_SET": -1, "K_STEP": -2, "K_GET": -3, "K_RANGE": -4,
          "K_TERMINATE": -5, "K_ME": -6, "K_CALLBACK": -7, "K_INEXACT": -8,
          "K_CONVERT": -9}
KINDS = {"FMI2_CS": 0, "FMI3_CS": 1, "ME_FIXED": 2, "CALLBACK": 3}
TYPES = {"T_F8": 0, "T_F4": 1, "T_I1": 2, "T_U1": 3, "T_I2": 4, "T_U2": 5, "T_I4": 6, "T_U4": 7,
         "T_I8": 8, "T_U8": 9, "T_BOOL": 10}
ROUND = {"R_NEAREST": 0, "R_FLOOR": 1, "R_CEIL": 2, "R_TRUNC": 3}
HB = {"HB_TIME": _hb.HB_TIME, "HB_WHAT": _hb.HB_WHAT, "HB_STEPS": _hb.HB_STEPS,
      "HB_PHASE": _hb.HB_PHASE, "HB_OTHER": int(_hb.HB_OTHER)}
ENUMS = {**STATUS, **KINDS, **TYPES, **ROUND, **HB}
(K_OK, K_BLOCK_FULL, K_SET, K_STEP, K_GET, K_RANGE, K_TERMINATE, K_ME, K_CALLBACK, K_INEXACT,
 K_CONVERT) = STATUS.values()
_KIND_OF = {"fmi2_cs": "FMI2_CS", "fmi3_cs": "FMI3_CS", "me_fixed": "ME_FIXED", "callback": "CALLBACK"}
_TYPE_OF = {"f8": "T_F8", "f4": "T_F4", "i1": "T_I1", "u1": "T_U1", "i2": "T_I2", "u2": "T_U2",
            "i4": "T_I4", "u4": "T_U4", "i8": "T_I8", "u8": "T_U8", "b1": "T_BOOL"}
_ROUND_OF = {"nearest": "R_NEAREST", "floor": "R_FLOOR", "ceil": "R_CEIL", "truncate": "R_TRUNC"}
_ME_CALLS = {1: "setTime", 2: "setContinuousStates", 3: "getDerivatives"}
_CALLBACK = CFUNCTYPE(c_int, c_int64, c_double, c_double)


class KernelLayoutError(Unsupported):
    """The compiled kernel's structs or enums differ from this module's (a stale build)."""


class _Port(Structure):
    _fields_ = [("fn", c_void_p), ("comp", c_void_p), ("vrs", c_void_p), ("n", c_int64),
                ("n_values", c_int32), ("type", c_int32), ("typed", c_void_p), ("values", c_void_p),
                ("exact", c_void_p)]


class _Unit(Structure):
    _fields_ = [("kind", c_int32), ("rk4", c_int32), ("comp", c_void_p), ("do_step", c_void_p),
                ("event", c_void_p), ("terminate", c_void_p), ("early", c_void_p), ("last", c_void_p),
                ("n_in", c_int64), ("in_index", c_void_p), ("in_values", c_void_p),
                ("scale", c_void_p), ("shift", c_void_p),
                ("n_round", c_int64), ("round_idx", c_void_p), ("round_mode", c_void_p),
                ("n_check", c_int64), ("check_idx", c_void_p), ("check_lo", c_void_p),
                ("check_hi", c_void_p),
                ("n_in_ports", c_int64), ("n_out_ports", c_int64),
                ("in_ports", POINTER(_Port)), ("out_ports", POINTER(_Port)),
                ("set_time", c_void_p), ("set_x", c_void_p), ("get_dx", c_void_p), ("nx", c_int64),
                ("sub", c_double),
                ("x", c_void_p), ("xt", c_void_p), ("dx", c_void_p), ("k1", c_void_p),
                ("k2", c_void_p), ("k3", c_void_p), ("k4", c_void_p), ("xn", c_void_p),
                ("me_time", c_void_p)]


class _State(Structure):
    _fields_ = [("h", c_double), ("n_units", c_int64), ("units", POINTER(_Unit)),
                ("n_sig", c_int64), ("sig_index", c_void_p), ("sig_samples", c_void_p),
                ("bus", c_void_p), ("hb", c_void_p), ("log_seq", c_void_p),
                ("every", c_int64), ("n_rec", c_int64), ("rec_index", c_void_p),
                ("n_conv", c_int64), ("conv_cols", c_void_p), ("conv_scale", c_void_p),
                ("conv_shift", c_void_p),
                ("xbus", c_void_p), ("n_xrec", c_int64), ("xrec_cols", c_void_p), ("xrec_index", c_void_p),
                ("block", c_void_p), ("block_rows", c_int64), ("rows", c_int64), ("k_done", c_int64),
                ("err_unit", c_int32), ("err_port", c_int32), ("err_status", c_int32),
                ("err_pad", c_int32), ("err_seq", c_int64)]


class _RhsData(Structure):
    _fields_ = [("comp", c_void_p), ("set_time", c_void_p), ("set_x", c_void_p), ("get_dx", c_void_p),
                ("get_z", c_void_p), ("nv_data", c_void_p), ("nx", c_int64), ("nz", c_int64)]


STRUCTS = {"port": _Port, "unit": _Unit, "state": _State, "rhs_data": _RhsData}  # C name -> ctypes


class _LayoutRow(Structure):
    _fields_ = [("what", c_int32), ("name", c_char_p), ("value", c_int64)]


def expected_layout() -> list[tuple[str, str, int]]:
    """This module's side of the layout, in kernel_layout()'s form: (what, name, value) with
    what "field" (name "struct.field", its offset), "size" (a struct's sizeof) or "enum"."""
    rows = []
    for cname, st in STRUCTS.items():
        rows += [("field", f"{cname}.{f}", getattr(st, f).offset) for f, _ in st._fields_]
        rows.append(("size", cname, ctypes.sizeof(st)))
    rows += [("enum", name, value) for name, value in ENUMS.items()]
    return rows


def kernel_layout(lib: ctypes.CDLL) -> list[tuple[str, str, int]]:
    """The layout a compiled kernel exports (kernel.c's kernel_layout)."""
    f = lib.kernel_layout
    f.argtypes, f.restype = [POINTER(POINTER(_LayoutRow))], c_int64
    ptr = POINTER(_LayoutRow)()
    n = f(ctypes.byref(ptr))
    what = {0: "size", 1: "field", 2: "enum"}
    return [(what.get(ptr[i].what, str(ptr[i].what)), ptr[i].name.decode(), ptr[i].value) for i in range(n)]


def _item(what: str, name: str, value: int) -> str:
    if what == "field":
        struct, _, field = name.partition(".")
        return f"struct {struct} field '{field}' at offset {value}"
    if what == "size":
        return f"struct {name} of {value} bytes"
    return f"enum {name} = {value}"


def layout_difference(kernel: list[tuple[str, str, int]], python: list[tuple[str, str, int]]) -> str | None:
    """The first item (in `python`'s order, then the kernel's extras) in which the two
    layouts differ, in words; None when they agree."""
    k = {(w, n): v for w, n, v in kernel}
    py = {(w, n) for w, n, _ in python}

    def extra(prefix: str) -> str | None:
        for w, n, v in kernel:
            if (w, n) not in py and n.startswith(prefix):
                return f"{_item(w, n, v)} is not in Python"
        return None

    for w, n, v in python:
        if w == "size" and extra(f"{n}."):  # a field the kernel added explains its size
            return extra(f"{n}.")
        if (w, n) not in k:
            return f"{_item(w, n, v)} in Python is not in the kernel"
        if k[w, n] != v:
            return f"{_item(w, n, k[w, n])}, Python expects {v}"
    return extra("")


def load(path: Path | str) -> ctypes.CDLL:
    """A built kernel, its layout checked against this module's (KernelLayoutError if not)."""
    lib = ctypes.CDLL(str(path))
    try:
        exported = kernel_layout(lib)
    except AttributeError:
        raise KernelLayoutError(f"compiled kernel {path} exports no kernel_layout; rebuild") from None
    diff = layout_difference(exported, expected_layout())
    if diff is not None:
        raise KernelLayoutError(f"compiled kernel layout differs from {__name__}: {diff}; rebuild")
    lib.run_steps.argtypes = [POINTER(_State), c_int64, c_int64]
    lib.run_steps.restype = c_int32
    lib.kernel_nop.argtypes = [POINTER(_State)]
    lib.kernel_nop.restype = c_int32
    return lib


# ------------------------------------------------------------------ building the kernel
_lib: ctypes.CDLL | None = None
_lib_error: str | None = None


def cache_dir() -> Path:
    env = os.environ.get("ICPWB_KERNEL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "icpwb" / "ckernel"


def _key(cc_path: str) -> str:
    h = hashlib.sha256(SOURCE.read_bytes())
    st = os.stat(cc_path)
    h.update(" ".join(CFLAGS + [cc_path, str(st.st_size), str(st.st_mtime_ns),
                                platform.machine()]).encode())
    return h.hexdigest()[:20]


def compile_kernel(cc: str, so: Path, source: Path = SOURCE) -> None:
    """Compile `source` (a kernel.c) with the kernel's flags into the shared library `so`
    (mode 0700, whatever the umask)."""
    so.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=so.parent)
    os.close(fd)
    try:
        done = subprocess.run([cc, *CFLAGS, str(source), "-o", tmp, "-lm"], capture_output=True, text=True)
        if done.returncode != 0:
            raise Unsupported(f"compiling {source.name} failed: {done.stderr.strip()[:300]}")
        os.chmod(tmp, 0o700)
        os.replace(tmp, so)  # atomic: concurrent runs may build the same kernel
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def not_private(path: Path) -> str | None:
    """Why `path` could hold code another user put there (None: it cannot): it does not
    belong to this user, or its group or others may write it."""
    st = os.stat(path)
    if st.st_uid != os.getuid():
        return f"{path} belongs to uid {st.st_uid}, not to this user ({os.getuid()})"
    who = [w for w, bit in (("group", 0o020), ("others", 0o002)) if st.st_mode & bit]
    if who:
        return f"{path} is writable by {' and '.join(who)} (mode {st.st_mode & 0o777:o})"
    return None


def _cached(cc_path: str, key: str) -> Path | None:
    """The kernel in the cache directory, built there if missing or not private; None
    when the directory cannot be used (missing and not creatable, or not private)."""
    d = cache_dir()
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not_private(d) is not None:
            return None
        so = d / f"kernel-{key}.so"
        if not so.exists() or not_private(so) is not None:
            compile_kernel(cc_path, so)  # replaces a file that is not private
        return so
    except OSError:  # an unwritable cache
        return None


def library() -> ctypes.CDLL:
    """The compiled kernel (built at first use); Unsupported when it cannot be had.

    Loaded only from a cache directory that this user owns and no one else may write
    (`not_private`, on the directory and on the .so); else built into a fresh private
    temporary directory (tempfile.mkdtemp), loaded and removed, never a shared path."""
    global _lib, _lib_error, loaded_from
    if _lib is not None:
        return _lib
    if _lib_error is not None:
        raise Unsupported(_lib_error)
    try:
        cc = os.environ.get("CC", "gcc")
        cc_path = shutil.which(cc)
        if cc_path is None:
            raise Unsupported(f"no C compiler ('{cc}' not found) to build the compiled master loop")
        key = _key(cc_path)
        so = _cached(cc_path, key)
        if so is not None:
            lib = load(so)
        else:
            private = Path(tempfile.mkdtemp(prefix="icpwb-ckernel-"))
            so = private / f"kernel-{key}.so"
            try:
                compile_kernel(cc_path, so)
                lib = load(so)  # the mapping outlives the file
            except OSError as exc:
                raise Unsupported(f"cannot build the compiled master loop in {private}: "
                                  f"{exc.strerror}") from None
            finally:
                shutil.rmtree(private, ignore_errors=True)
        _lib, loaded_from = lib, so
        return lib
    except Unsupported as exc:
        _lib_error = str(exc)
        raise


loaded_from: Path | None = None  # the .so the kernel was loaded from (a private temporary one: removed)


# ------------------------------------------------------------------ the stepper
def _type_code(dtype) -> int:
    dt = np.dtype(dtype)
    return TYPES[_TYPE_OF["b1" if dt == np.bool_ else f"{dt.kind}{dt.itemsize}"]]


class CompiledStepper:
    """The run's steps in C (the `Stepper` interface); construct after initialisation.
    Unsupported (with the reason) when the kernel cannot step this plant."""

    name = "compiled"

    def __init__(self, bus: np.ndarray, wiring: list, hb, signals: list[tuple[int, np.ndarray]],
                 rows: TraceRows, every: int, h: float):
        self.lib = library()
        self.wiring, self.traces = wiring, rows.traces
        self._keep: list = []  # every buffer the kernel points into
        self.calls: list[tuple[list[RawCall], list[RawCall]]] = []  # (set, get) calls of each unit
        self.me: list[tuple[object, np.ndarray]] = []  # (ME instance, its clock cell)
        self.callbacks: dict[int, object] = {}  # unit index -> the do_step the kernel calls back
        self.callback_error: BaseException | None = None
        self._callback = _CALLBACK(self._step_callback)
        self._rhs: list[tuple[object, _RhsData]] = []  # (native_rhs of an instance, its user data)
        units = (_Unit * max(len(wiring), 1))()
        for i, w in enumerate(wiring):
            self._unit(i, units[i], w)
        s = self.state = _State()
        s.h, s.n_units, s.units = h, len(wiring), units
        self._keep.append(units)
        sig_index = self._arr([idx for idx, _ in signals], np.int64)
        samples = [np.ascontiguousarray(x, dtype=np.float64) for _, x in signals]
        self._keep += samples
        ptrs = (c_void_p * max(len(samples), 1))(*[x.ctypes.data for x in samples])
        self._keep.append(ptrs)
        s.n_sig, s.sig_index, s.sig_samples = len(samples), sig_index, ctypes.addressof(ptrs)
        if bus.dtype != np.float64 or not bus.flags.c_contiguous:
            raise Unsupported("the bus is not a contiguous float64 array")
        s.bus = bus.ctypes.data
        self.bus, self.rows = bus, rows
        self.hb_user = hb
        if isinstance(hb, np.ndarray) and hb.dtype == np.float64 and hb.flags.c_contiguous \
                and hb.flags.writeable and hb.size >= 4:
            self.hb = None  # the kernel writes the caller's heartbeat (shared memory) itself
            s.hb = hb.ctypes.data
        else:  # a list: the kernel writes a copy, put back after each call
            self.hb = np.array([float(x) for x in hb[:4]])
            s.hb = self.hb.ctypes.data
        s.log_seq = ctypes.addressof(MessageLog.seq_cell)
        MessageLog.seq_cell.value = MessageLog.seq
        s.every = every
        s.n_rec, s.rec_index = len(rows.rec_index), self._arr(rows.rec_index, np.int64)
        s.n_conv = len(rows.rec_cols)
        s.conv_cols = self._arr(rows.rec_cols, np.int64)
        s.conv_scale, s.conv_shift = self._arr(rows.rec_scale), self._arr(rows.rec_shift)
        s.xbus = self._xbus(rows.xbus).ctypes.data
        s.n_xrec = len(rows.xcols)
        s.xrec_cols, s.xrec_index = self._arr(rows.xcols, np.int64), self._arr(rows.xindex, np.int64)
        traces = self.traces
        block = getattr(traces, "block", None)
        if not isinstance(block, np.ndarray) or block.dtype != np.float64 or not block.flags.c_contiguous \
                or block.ndim != 2 or block.shape[1] != len(rows.rec_index) + 1 \
                or not isinstance(getattr(traces, "rows", None), int):
            raise Unsupported("the trace stream does not expose a float64 row block")
        s.block, s.block_rows = block.ctypes.data, block.shape[0]
        self._state_ref = ctypes.byref(s)
        self._run = self.lib.run_steps
        self.k_done = 0
        # Last, when nothing can refuse the plant any more: CVode's compiled callbacks.
        for install, data in self._rhs:
            install(address(self.lib.cvode_rhs), address(self.lib.cvode_roots), data)

    def _xbus(self, xbus: np.ndarray) -> np.ndarray:
        """The exact cells the kernel reads (the trace rows' xbus): every 64-bit input
        port that copies cells must copy from this one array."""
        if xbus.dtype != np.uint64 or not xbus.flags.c_contiguous:
            raise Unsupported("the exact side path is not a contiguous uint64 array")
        for in_calls, _ in self.calls:
            for c in in_calls:
                if c.exact is not None and getattr(c.port, "_xbus", None) is not xbus:
                    raise Unsupported(f"{c.port.fmu.name}: a 64-bit port copies from other exact cells")
        self._keep.append(xbus)
        return xbus

    def _arr(self, values, dtype=np.float64) -> int:
        a = np.ascontiguousarray(np.asarray(values, dtype=dtype))
        if a.size == 0:
            a = np.zeros(1, dtype=dtype)
        self._keep.append(a)
        return a.ctypes.data

    def _unit(self, i: int, cu: _Unit, w) -> None:
        u = w.unit
        ep = u.kernel_entry_points()
        cu.kind, cu.comp = KINDS[_KIND_OF[ep.kind]], ep.comp
        if ep.kind in ("fmi2_cs", "fmi3_cs"):
            cu.do_step = ep.do_step
            cu.event, cu.terminate, cu.early, cu.last = ep.step_out
        elif ep.kind == "me_fixed":
            self._me(cu, u, ep)
        else:
            self.callbacks[i] = u.do_step
            cu.do_step = address(self._callback)
            if ep.native_rhs is not None:
                self._rhs.append((ep.native_rhs, self._rhs_data(ep)))
        in_calls, out_calls = w.in_port.raw_calls(True), w.out_port.raw_calls(False)
        in_values, prep = w.in_port.values, w.in_port.prep
        if len(w.in_index) != len(in_values):
            raise Unsupported(f"{u.name}: inputs and their port differ in length")
        cu.n_in, cu.in_index = len(w.in_index), self._arr(w.in_index, np.int64)
        cu.in_values = in_values.ctypes.data
        if prep is not None:
            if prep.scale is not None:
                cu.scale, cu.shift = self._arr(prep.scale), self._arr(prep.shift)
            r_idx = [int(j) for _, idx in prep.rounding for j in idx]
            r_mode = [ROUND[_ROUND_OF[m]] for m, idx in prep.rounding for _ in idx]
            cu.n_round, cu.round_idx, cu.round_mode = len(r_idx), self._arr(r_idx, np.int64), \
                self._arr(r_mode, np.int32)
            c_idx = [int(j) for idx, _, _, _ in prep.checked for j in idx]
            c_lo = [lo for idx, lo, _, _ in prep.checked for _ in idx]
            c_hi = [hi for idx, _, hi, _ in prep.checked for _ in idx]
            cu.n_check, cu.check_idx = len(c_idx), self._arr(c_idx, np.int64)
            cu.check_lo, cu.check_hi = self._arr(c_lo), self._arr(c_hi)
        for name, calls in (("in", in_calls), ("out", out_calls)):
            arr = (_Port * max(len(calls), 1))()
            for j, c in enumerate(calls):
                self._port(arr[j], c, u.name, self._keep)
            self._keep.append(arr)
            setattr(cu, f"n_{name}_ports", len(calls))
            setattr(cu, f"{name}_ports", arr)
        self.calls.append((in_calls, out_calls))

    @staticmethod
    def _port(cp: _Port, c: RawCall, unit: str, keep: list) -> None:
        for a in (c.values, c.typed):
            if not a.flags.c_contiguous:
                raise Unsupported(f"{unit}: a port buffer is not contiguous")
        cp.fn, cp.comp, cp.vrs, cp.n = c.fn, c.comp, c.vrs, c.n
        cp.n_values, cp.type = int(c.n_values), _type_code(c.typed.dtype)
        if (cp.type == TYPES["T_F8"]) != (c.typed.ctypes.data == c.values.ctypes.data):
            raise Unsupported(f"{unit}: a port aliases a buffer of another type")
        cp.typed, cp.values = c.typed.ctypes.data, c.values.ctypes.data
        if c.exact is not None:
            exact = np.ascontiguousarray(c.exact, dtype=np.int64)
            if len(exact) != c.n:
                raise Unsupported(f"{unit}: a port's exact cells differ from its length")
            keep.append(exact)
            cp.exact = exact.ctypes.data

    def _me(self, cu: _Unit, u, ep) -> None:
        cu.rk4 = int(ep.rk4)
        cu.set_time, cu.set_x, cu.get_dx = ep.set_time, ep.set_x, ep.get_dx
        cu.nx, cu.sub = ep.nx, ep.sub
        n = max(ep.nx, 1)
        for a in (ep.x, ep.xt, ep.dx):
            if a is None or a.dtype != np.float64 or not a.flags.c_contiguous or a.size < n:
                raise Unsupported(f"{u.name}: its state buffers are not contiguous float64 arrays")
        cu.x, cu.xt, cu.dx = ep.x.ctypes.data, ep.xt.ctypes.data, ep.dx.ctypes.data
        cu.k1, cu.k2, cu.k3, cu.k4, cu.xn = (self._arr(np.zeros(n)) for _ in range(5))
        clock = np.array([u.time])
        self._keep.append(clock)
        cu.me_time = clock.ctypes.data
        self.me.append((u, clock))

    @staticmethod
    def _rhs_data(ep) -> _RhsData:
        """The user data of cvode_rhs / cvode_roots over one ME instance's raw calls."""
        from fmpy.sundials.libraries import sundials_nvecserial

        return _RhsData(ep.comp, ep.set_time, ep.set_x, ep.get_dx, ep.get_z,
                        address(sundials_nvecserial.N_VGetArrayPointer_Serial), ep.nx, ep.nz)

    def _step_callback(self, i: int, t: float, h: float) -> int:
        """The kernel calls this for a unit of kind CALLBACK: its do_step, errors kept."""
        try:
            self.callbacks[i](t, h)
            return 0
        except BaseException as exc:  # raised again by run(), outside the C call
            self.callback_error = exc
            return 1

    # -------------------------------------------------------------- running
    def run(self, k0: int, k1: int) -> tuple[int, bool]:
        """Steps k0..k1-1 (fewer if the trace block fills): (next step, block full)."""
        s, traces = self.state, self.traces
        s.rows = traces.rows
        hb = self.hb
        if hb is not None:
            hb[:] = self.hb_user[:4]
        code = self._run(self._state_ref, k0, k1)
        traces.rows = s.rows
        self.k_done = s.k_done
        if hb is not None:
            self.hb_user[0], self.hb_user[1], self.hb_user[2] = hb[0], hb[1], hb[2]
        for u, clock in self.me:
            u.time = float(clock[0])
        if code < 0:
            if code == K_CALLBACK:
                exc, self.callback_error = self.callback_error, None
                raise exc
            raise self._error(code)
        return s.k_done, code == K_BLOCK_FULL

    def _error(self, code: int) -> FMUStepError:
        """The FMUStepError the Python stepper raises for the same failure."""
        s = self.state
        i, seq, st = s.err_unit, s.err_seq, s.err_status
        if code == K_CONVERT:  # the values it refused to convert are still in place: say it as Python does
            try:
                if i < 0:
                    r = self.rows
                    converted(self.bus[r.rec_index][r.rec_cols], r.rec_scale, r.rec_shift,
                              r.rec_names, "recorded")
                else:
                    p = self.wiring[i].in_port
                    converted(p.values, p.prep.scale, p.prep.shift, p.labels, "input")
            except FMUError as exc:
                return FMUStepError(str(exc))
            return FMUStepError("a unit conversion overflowed in the compiled stepper")
        w = self.wiring[i]
        u, t = w.unit, s.k_done * s.h
        if code in (K_SET, K_GET):
            call = self.calls[i][0 if code == K_SET else 1][s.err_port]
            return call.port.call_failed("set" if code == K_SET else "get", seq)
        if code == K_INEXACT:
            return self.calls[i][1][s.err_port].port.inexact(st - 1)
        if code == K_STEP:
            return u.step_failed(t, st, seq)
        if code == K_TERMINATE:
            return u.terminated(t, seq, s.h)
        if code == K_RANGE:
            why = w.in_port.prep.out_of_range(w.in_port.values)
            return u.step_error(why or "an input is outside its range", None)
        if code == K_ME:
            which = s.err_port
            if which == 4:
                return u.non_finite_state(u.time)
            if which == 3:  # the ME instance reads the sequence number after getDerivatives
                seq = MessageLog.seq
            return u.call_failed(_ME_CALLS[which], seq)
        return FMUStepError(f"{u.name}: the compiled stepper failed (code {code})")


def nop_call_us(repeats: int = 200000) -> float:
    """Microseconds of one ctypes call into the kernel (what a chunk costs on top)."""
    import time

    lib = library()
    st = _State()
    ref = ctypes.byref(st)
    f = lib.kernel_nop
    t0 = time.perf_counter()
    for _ in range(repeats):
        f(ref)
    return (time.perf_counter() - t0) / repeats * 1e6
