"""Model Exchange FMUs (FMI 2.0 and 3.0), integrated by the master.

An `MEInstance` looks like a Co-Simulation FMU to the master: its inputs are set, then
`do_step(t, h)` integrates it from t to t + h, then its outputs are read. Inside a step:

- Inputs. Continuous Real inputs are set in continuous-time mode as the master sets
  them (held over the step). Discrete inputs (Integer, Boolean, Enumeration, discrete
  Real) may only change in event mode: a change is kept until the step starts, then set
  in event mode, followed by event iteration. A change of inputs that flips the sign
  of an event indicator at the communication point is a state event there.
- Integration. `cvode` (default): fmpy's SUNDIALS CVODE (BDF, dense Newton), with a stop
  time at the end of the step (or the next time event), the FMU's event indicators as
  root functions, relative tolerance `rtol` and absolute tolerance `atol` (default
  rtol x each state's nominal), `max_step`. `euler` and `rk4`: explicit fixed sub-steps
  of at most `step` seconds (default: the communication step); a sub-step is shortened
  to land on a time event, and an event indicator that changes sign over a sub-step is a
  state event at its end (no root location).
- Events, as the standard says: a time event (nextEventTime reached), a state event (a
  root of an event indicator) or a step event (completedIntegratorStep asking for event
  mode, after each completed integrator step when the FMU needs that call) make the
  master enter event mode, iterate newDiscreteStates / updateDiscreteStates until no
  new discrete states are needed, return to continuous-time mode, re-read the states
  when they changed, take the next time event, and restart the integrator there.
- An FMU that asks to terminate ends the step with FMUTerminated (the run ends there,
  complete); a failing FMI call or an integrator failure with an FMUStepError naming
  the FMU, the time and what it logged.
"""
from __future__ import annotations

import ctypes
import shutil
from collections.abc import Callable
from ctypes import POINTER, byref, c_bool, c_double, c_int, c_size_t, c_void_p
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import types as fmi_types
from .types import REAL, EntryPoints, Unsupported, address
from .fmu import FMUBase, FMUError, FMUStepError, FMUTerminated, MessageLog, PortSpec, VarInfo, sha256

CV_BDF, CV_NORMAL, CV_ONE_STEP = 2, 1, 2
CV_SUCCESS, CV_TSTOP_RETURN, CV_ROOT_RETURN = 0, 1, 2


@dataclass(frozen=True)
class Solver:
    """How the master integrates one Model Exchange FMU."""

    method: str = "cvode"  # cvode | euler | rk4
    rtol: float = 1e-6
    atol: float | None = None  # None: rtol x nominal of each state
    max_step: float | None = None  # cvode: largest internal step (None: unlimited)
    step: float | None = None  # euler, rk4: sub-step (None: the communication step)
    max_num_steps: int = 100000  # cvode: internal steps per communication step

    @classmethod
    def of(cls, spec) -> "Solver":
        if spec is None:
            return cls()
        if isinstance(spec, Solver):
            return spec
        data = spec if isinstance(spec, dict) else spec.model_dump()
        return cls(**{k: v for k, v in data.items() if v is not None})

    def describe(self) -> str:
        if self.method == "cvode":
            return (f"cvode (BDF), rtol {self.rtol:g}, atol "
                    f"{'rtol x nominal' if self.atol is None else f'{self.atol:g}'}"
                    + (f", max_step {self.max_step:g} s" if self.max_step else ""))
        return f"{self.method}, step {'= communication step' if self.step is None else f'{self.step:g} s'}"


# ------------------------------------------------------------------------ CVODE
class _CVode:
    """fmpy's SUNDIALS CVODE bindings around one ME instance's raw calls."""

    def __init__(self, me: "MEInstance", t0: float, solver: Solver):
        from fmpy.sundials import (CVodeCreate, CVodeInit, CVodeRootInit, CVodeSetLinearSolver,
                                   CVodeSetMaxNumSteps, CVodeSetMaxStep, CVodeSetNoInactiveRootWarn,
                                   CVodeSVtolerances, CVRhsFn, CVRootFn, N_VNew_Serial,
                                   SUN_COMM_NULL, SUNContext, SUNContext_Create,
                                   SUNContext_PushErrHandler, SUNDenseMatrix, SUNErrHandlerFn,
                                   SUNLinSol_Dense)
        from fmpy.sundials.libraries import sundials_cvode, sundials_nvecserial

        self.me = me
        self.nx = max(me.nx, 1)  # no states: one dummy state with zero derivative
        self.nz = me.nz
        self.error: str | None = None
        self.ctx = SUNContext()
        _ok(SUNContext_Create(SUN_COMM_NULL, byref(self.ctx)), "SUNContext_Create")
        self.y = N_VNew_Serial(self.nx, self.ctx)
        self.abstol = N_VNew_Serial(self.nx, self.ctx)
        get_ptr = sundials_nvecserial.N_VGetArrayPointer_Serial
        get_ptr.argtypes, get_ptr.restype = [c_void_p], POINTER(c_double)
        self._ptr = get_ptr
        self.ppy = get_ptr(self.y)
        self.py = np.ctypeslib.as_array(self.ppy, (self.nx,))
        self.py_tol = np.ctypeslib.as_array(get_ptr(self.abstol), (self.nx,))
        self.solver = solver
        self.load_states()
        self.mem = CVodeCreate(CV_BDF, self.ctx)
        native = me.native_rhs
        if native is not None:  # compiled functions over the same FMI calls (see integrate_with)
            self._f, self._g = CVRhsFn(native[0]), CVRootFn(native[1])
        else:
            self._f, self._g = CVRhsFn(self._rhs), CVRootFn(self._roots)
        self._eh = SUNErrHandlerFn(self._on_error)
        _ok(CVodeInit(self.mem, self._f, t0, self.y), "CVodeInit")
        if native is not None:
            set_data = fmi_types.bind(sundials_cvode, "CVodeSetUserData", [c_void_p, c_void_p])
            _ok(set_data(self.mem, ctypes.addressof(native[2])), "CVodeSetUserData")
        _ok(CVodeSVtolerances(self.mem, solver.rtol, self.abstol), "CVodeSVtolerances")
        if self.nz:
            _ok(CVodeRootInit(self.mem, self.nz, self._g), "CVodeRootInit")
            _ok(CVodeSetNoInactiveRootWarn(self.mem), "CVodeSetNoInactiveRootWarn")
        self.A = SUNDenseMatrix(self.nx, self.nx, self.ctx)
        self.LS = SUNLinSol_Dense(self.y, self.A, self.ctx)
        _ok(CVodeSetLinearSolver(self.mem, self.LS, self.A), "CVodeSetLinearSolver")
        if solver.max_step:
            _ok(CVodeSetMaxStep(self.mem, solver.max_step), "CVodeSetMaxStep")
        _ok(CVodeSetMaxNumSteps(self.mem, solver.max_num_steps), "CVodeSetMaxNumSteps")
        _ok(SUNContext_PushErrHandler(self.ctx, self._eh, None), "SUNContext_PushErrHandler")
        self._cvode = fmi_types.bind(sundials_cvode, "CVode",
                                     [c_void_p, c_double, c_void_p, POINTER(c_double), c_int])
        self._stop = fmi_types.bind(sundials_cvode, "CVodeSetStopTime", [c_void_p, c_double])
        self._reinit = fmi_types.bind(sundials_cvode, "CVodeReInit", [c_void_p, c_double, c_void_p])
        self._rootinfo = fmi_types.bind(sundials_cvode, "CVodeGetRootInfo", [c_void_p, POINTER(c_int)])
        self._free = fmi_types.bind(sundials_cvode, "CVodeFree", [POINTER(c_void_p)], None)
        self.tret = c_double(t0)
        self._tret_ref = byref(self.tret)
        self.roots = (c_int * max(self.nz, 1))()

    def load_states(self) -> None:
        """y and the absolute tolerances from the FMU's current states and nominals."""
        me, s = self.me, self.solver
        if me.nx:
            me.get_x()
            self.py[:] = me.x
            if s.atol is not None:
                self.py_tol[:] = s.atol
            else:
                me.get_nominals()
                self.py_tol[:] = s.rtol * np.abs(me.nominals)
                self.py_tol[self.py_tol == 0] = s.rtol
        else:
            self.py[:] = 0.0
            self.py_tol[:] = s.rtol

    def _on_error(self, line, func, file, msg, code, udata, ctx) -> None:
        self.error = f"{func.decode(errors='replace')}: {msg.decode(errors='replace')}"

    def _rhs(self, t, y, ydot, udata) -> int:
        me = self.me
        if me._set_time(me._comp, t) > 1:
            return -1
        if me.nx:
            if me._set_x(me._comp, self._ptr(y), me.nx) > 1:
                return -1
            return -1 if me._get_dx(me._comp, self._ptr(ydot), me.nx) > 1 else 0
        self._ptr(ydot)[0] = 0.0
        return 0

    def _roots(self, t, y, gout, udata) -> int:
        me = self.me
        if me._set_time(me._comp, t) > 1:
            return -1
        if me.nx and me._set_x(me._comp, self._ptr(y), me.nx) > 1:
            return -1
        return -1 if me._get_z(me._comp, gout, me.nz) > 1 else 0

    def advance(self, t_stop: float, one_step: bool) -> tuple[float, bool]:
        """Integrate towards t_stop; (time reached, a root was found)."""
        self._stop(self.mem, t_stop)
        flag = self._cvode(self.mem, t_stop, self.y, self._tret_ref, CV_ONE_STEP if one_step else CV_NORMAL)
        if flag < 0:
            raise FMUStepError(f"{self.me.name}: CVode failed at t={self.tret.value:.9g} s "
                               f"(flag {flag}): {self.error or 'no message'}"
                               + self.me._said(None))
        return self.tret.value, flag == CV_ROOT_RETURN

    def restart(self, t: float) -> None:
        self.load_states()
        _ok(self._reinit(self.mem, t, self.y), "CVodeReInit")

    def free(self) -> None:
        if getattr(self, "mem", None):
            self._free(byref(c_void_p(self.mem)))
            self.mem = None


# The one fixed-step formula in Python. The compiled stepper (cosim/step/c/kernel.c,
# me_step) has its own copy in C because it steps an ME FMU without returning to Python
# between sub-steps, where a call back into this function per sub-step would cost more
# than the whole step; calling C from here instead would make the reference depend on
# the compiler. So this function is the reference, and the C one is tested against it
# bit for bit (tests/test_ckernel.py: the kernel's me_step on an analytic ODE against
# this function, and ME plants with euler and rk4 through both steppers), in the same
# operation order: dt / 2 * k, ((k1 + 2 k2) + 2 k3) + k4.
def fixed_step(deriv: Callable[[float, np.ndarray], np.ndarray], t0: float, x: np.ndarray, dt: float,
               rk4: bool) -> np.ndarray:
    """The state after one explicit sub-step of dt from (t0, x): classic RK4, or Euler;
    deriv(t, x) gives the derivatives."""
    k1 = deriv(t0, x)
    if not rk4:
        return x + dt * k1
    k2 = deriv(t0 + dt / 2, x + dt / 2 * k1)
    k3 = deriv(t0 + dt / 2, x + dt / 2 * k2)
    k4 = deriv(t0 + dt, x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _ok(status: int, what: str) -> None:
    if status != CV_SUCCESS:
        raise FMUError(f"CVode set-up failed in {what} (flag {status})")


# ------------------------------------------------------------------------ the instance
class MEInstance(FMUBase):
    """A Model Exchange FMU (FMI 2.0 or 3.0) with the master's integrator around it."""

    interface = "ModelExchange"

    def __init__(self, path: Path | str, name: str | None, md, solver=None):
        path = Path(path)
        self.path, self.name = path, name or md.modelName
        self._load_description(md)
        self.fmi_version = "3.0" if md.fmiVersion.startswith("3.") else "2.0"
        self.solver = Solver.of(solver)
        self.sha256 = sha256(path)
        self._specs = None
        self._closed = False
        self._cv: _CVode | None = None
        self.nx = int(md.numberOfContinuousStates or 0)
        self.nz = int(md.numberOfEventIndicators or 0)
        me = md.modelExchange
        self.needs_completed = bool(getattr(me, "needsCompletedIntegratorStep", False))
        self._unzipped = self._extract(path)
        self.log = MessageLog(self.name)
        try:
            if self.fmi_version == "2.0":
                from fmpy.fmi2 import FMU2Model

                self.fmu = FMU2Model(guid=md.guid, unzipDirectory=self._unzipped,
                                     modelIdentifier=me.modelIdentifier, instanceName=self.log.instance_name)
                self.fmu.instantiate(callbacks=MessageLog.callbacks())
            else:
                from fmpy.fmi3 import FMU3Model

                from .fmi3 import logger_for

                self._logger = logger_for(self.log)
                self.fmu = FMU3Model(guid=md.instantiationToken or md.guid, unzipDirectory=self._unzipped,
                                     modelIdentifier=me.modelIdentifier, instanceName=self.name)
                self.fmu.instantiate(loggingOn=False, logMessage=self._logger)
        except Exception as exc:
            shutil.rmtree(self._unzipped, ignore_errors=True)
            said = self.log.last()
            said = "" if said.startswith("(the FMU logged no") else f"; the FMU logged: {said}"
            self.log.release()
            cs = ("the FMU offers no Co-Simulation interface, and its Model Exchange binary "
                  if md.coSimulation is None else "its Model Exchange binary ")
            raise FMUError(f"{path}: {cs}cannot be loaded ({exc}){said}".splitlines()[0]) from None
        self.slave = self.fmu
        self._comp = self.fmu.component
        self._bind()
        self.x = np.zeros(max(self.nx, 1))
        self.dx = np.zeros(max(self.nx, 1))
        self.nominals = np.ones(max(self.nx, 1))
        self.z = np.zeros(max(self.nz, 1))
        self._zp: list[float] = []  # the event indicators at the last look
        self._px = self.x.ctypes.data_as(POINTER(c_double))
        self._xt = np.zeros(max(self.nx, 1))
        self._pxt = self._xt.ctypes.data_as(POINTER(c_double))
        self._pdx = self.dx.ctypes.data_as(POINTER(c_double))
        self._pnom = self.nominals.ctypes.data_as(POINTER(c_double))
        self._pz = self.z.ctypes.data_as(POINTER(c_double))
        self.time = 0.0
        self.next_event: float | None = None
        self._mode = "instantiated"
        self._pending: list = []
        self.events = {"time": 0, "state": 0, "step": 0, "input": 0}
        self.native_rhs: tuple[int, int, object] | None = None  # see integrate_with

    def _bind(self) -> None:
        dll, vp, P, sz = self.fmu.dll, c_void_p, POINTER, c_size_t
        b = fmi_types.bind
        if self.fmi_version == "2.0":
            self._set_time = b(dll, "fmi2SetTime", [vp, c_double])
            self._set_x = b(dll, "fmi2SetContinuousStates", [vp, P(c_double), sz])
            self._get_x_raw = b(dll, "fmi2GetContinuousStates", [vp, P(c_double), sz])
            self._get_dx = b(dll, "fmi2GetDerivatives", [vp, P(c_double), sz])
            self._get_z = b(dll, "fmi2GetEventIndicators", [vp, P(c_double), sz])
            self._get_nom = b(dll, "fmi2GetNominalsOfContinuousStates", [vp, P(c_double), sz])
            self._completed = b(dll, "fmi2CompletedIntegratorStep", [vp, c_int, P(c_int), P(c_int)])
            self._enter, self._term = c_int(0), c_int(0)
        else:
            self._set_time = b(dll, "fmi3SetTime", [vp, c_double])
            self._set_x = b(dll, "fmi3SetContinuousStates", [vp, P(c_double), sz])
            self._get_x_raw = b(dll, "fmi3GetContinuousStates", [vp, P(c_double), sz])
            self._get_dx = b(dll, "fmi3GetContinuousStateDerivatives", [vp, P(c_double), sz])
            self._get_z = b(dll, "fmi3GetEventIndicators", [vp, P(c_double), sz])
            self._get_nom = b(dll, "fmi3GetNominalsOfContinuousStates", [vp, P(c_double), sz])
            self._completed = b(dll, "fmi3CompletedIntegratorStep", [vp, c_bool, P(c_bool), P(c_bool)])
            self._enter, self._term = c_bool(False), c_bool(False)
        self._completed_refs = (byref(self._enter), byref(self._term))

    @property
    def label(self) -> str:
        return f"FMI {self.fmi_version} ME, {self.solver.describe()}"

    # -- what a compiled stepper calls ------------------------------------------------
    def _entry_points(self) -> EntryPoints:
        calls = dict(set_time=address(self._set_time), set_x=address(self._set_x),
                     get_dx=address(self._get_dx), get_z=address(self._get_z), nx=self.nx, nz=self.nz)
        comp, s = address(self._comp), self.solver
        if s.method == "cvode":
            return EntryPoints("callback", comp, reason="Model Exchange with cvode (the integrator steps "
                               "in Python, over a compiled right-hand side)", native_rhs=self.integrate_with,
                               **calls)
        why = ("event indicators" if self.nz else "a time event" if self.next_event is not None
               else "completedIntegratorStep" if self.needs_completed else
               "pending discrete inputs" if self._pending else None)
        if why:
            return EntryPoints("callback", comp, reason=f"Model Exchange FMU with {why} (events are "
                               f"handled in Python)", **calls)
        return EntryPoints("me_fixed", comp, rk4=s.method == "rk4", sub=float(s.step or 0.0), x=self.x,
                           xt=self._xt, dx=self.dx, **calls)

    def integrate_with(self, rhs: int, roots: int, user_data) -> None:
        """CVode calls the C functions at `rhs` (a CVRhsFn) and `roots` (a CVRootFn) with
        `user_data` (a ctypes object, kept alive here) instead of the Python ones; they must
        make the same FMI calls. Restarts the integrator at the current time."""
        self.native_rhs = (rhs, roots, user_data)
        if self._cv is not None:
            self._cv.free()
            self._cv = _CVode(self, self.time, self.solver)

    # -- ports and start values ----------------------------------------------------
    def port_key(self, v: VarInfo) -> str:
        if self.fmi_version == "2.0":
            return "Integer" if v.type == "Enumeration" else v.type
        return "Int64" if v.type == "Enumeration" else ("Real" if v.type == "Float64" else v.type)

    def port_specs(self) -> dict[str, PortSpec]:
        if self._specs is None:
            if self.fmi_version == "2.0":
                from .fmu import FMUInstance

                self._specs = FMUInstance.port_specs(self)  # the same fmi2Get*/Set* calls
            else:
                from .fmi3 import FMI3Common

                self._specs = FMI3Common.port_specs(self)
        return self._specs

    def port(self, names: list[str], values: np.ndarray | None = None, prep=None,
             typed: np.ndarray | None = None):
        group = super().port(names, values, prep, typed)
        if not hasattr(group, "ports"):
            return group
        # Discrete inputs may change only in event mode: defer them to do_step.
        offset = 0
        for i, p in enumerate(group.ports):
            vs = [self.var(n) for n in names[offset:offset + p.n]]
            offset += p.n
            if any(v.causality == "input" and (v.kind != REAL or v.variability == "discrete") for v in vs):
                group.ports[i] = _Deferred(p, self)
        return group

    def _setters(self) -> dict:
        f = self.fmu
        if self.fmi_version == "2.0":
            return {"Integer": f.setInteger, "Enumeration": f.setInteger, "Boolean": f.setBoolean,
                    "String": f.setString, "Real": f.setReal}
        from .fmi3 import fmi3_setters

        return fmi3_setters(f)

    # -- raw helpers ----------------------------------------------------------------
    def _said(self, seq: int | None) -> str:
        msg = self.log.last(seq or 0)
        return "" if msg.startswith("(the FMU logged no") else f"; the FMU logged: {msg}"

    def _check(self, status: int, what: str, seq: int) -> None:
        if status > 1:
            raise self.call_failed(what, seq)

    def call_failed(self, what: str, seq: int) -> FMUStepError:
        """An ME call (`what`) at the current time failed."""
        return FMUStepError(f"{self.name}: {what} at t={self.time:.9g} s failed: {self.log.last(seq)}")

    def non_finite_state(self, t: float) -> FMUStepError:
        """A fixed step to t left a state NaN or infinite."""
        return FMUStepError(f"{self.name}: {self.solver.method} step to t={t:.9g} s gave a "
                            f"non-finite state")

    def get_x(self) -> None:
        if self.nx:
            self._check(self._get_x_raw(self._comp, self._px, self.nx), "getContinuousStates", MessageLog.seq)

    def get_nominals(self) -> None:
        if self.nx:
            self._check(self._get_nom(self._comp, self._pnom, self.nx), "getNominalsOfContinuousStates",
                        MessageLog.seq)

    def get_z(self) -> np.ndarray:
        if self.nz:
            self._check(self._get_z(self._comp, self._pz, self.nz), "getEventIndicators", MessageLog.seq)
        return self.z

    def _fmpy(self, what: str, fn, *args):
        seq = MessageLog.seq
        try:
            return fn(*args)
        except Exception:
            raise self.call_failed(what, seq) from None

    # -- initialisation ---------------------------------------------------------------
    def initialise(self, start_time: float = 0.0) -> None:
        seq = MessageLog.seq
        self.time = start_time
        try:
            if self.fmi_version == "2.0":
                self.fmu.setupExperiment(tolerance=self.solver.rtol, startTime=start_time)
                self._apply_start()
                seq = MessageLog.seq
                self.fmu.enterInitializationMode()
            else:
                self._apply_start()
                seq = MessageLog.seq
                self.fmu.enterInitializationMode(tolerance=self.solver.rtol, startTime=start_time)
        except FMUError:
            raise
        except Exception:
            raise FMUError(f"{self.name}: initialisation failed: {self.log.last(seq)}") from None
        self._mode = "init"

    def exit_initialisation(self) -> None:
        seq = MessageLog.seq
        try:
            self.fmu.exitInitializationMode()
        except Exception:
            raise FMUError(f"{self.name}: initialisation failed: {self.log.last(seq)}") from None
        self._mode = "event"
        self._event_iteration()  # the initial event iteration
        self._mode = "continuous"
        self._start_solver()
        self._remember_z()

    def _start_solver(self) -> None:
        if self.solver.method == "cvode":
            if self._cv is None:
                self._cv = _CVode(self, self.time, self.solver)
            else:
                self._cv.restart(self.time)
        else:
            self.get_x()

    # -- events -------------------------------------------------------------------------
    def _event_iteration(self) -> None:
        """newDiscreteStates / updateDiscreteStates until done; continuous-time mode after."""
        f = self.fmu
        for _ in range(1000):
            if self.fmi_version == "2.0":
                more, term, _nom, _vals, defined, t_next = self._fmpy("newDiscreteStates", f.newDiscreteStates)
            else:
                more, term, _nom, _vals, defined, t_next = self._fmpy("updateDiscreteStates",
                                                                       f.updateDiscreteStates)
            if term:
                raise FMUTerminated(self.name, self.time, self.log.last(0))
            if not more:
                break
        else:
            raise FMUStepError(f"{self.name}: event iteration at t={self.time:.9g} s did not "
                               f"converge in 1000 iterations")
        self.next_event = float(t_next) if defined else None
        self._fmpy("enterContinuousTimeMode", f.enterContinuousTimeMode)

    def _handle_event(self, kind: str) -> None:
        self.events[kind] += 1
        self._fmpy("enterEventMode", self.fmu.enterEventMode)
        self._mode = "event"
        for p in self._pending:
            p.flush()
        self._pending.clear()
        self._event_iteration()
        self._mode = "continuous"
        self._start_solver()
        self._remember_z()

    def _completed_step(self) -> bool:
        """completedIntegratorStep when the FMU needs it; True if it asks for event mode."""
        if not self.needs_completed:
            return False
        seq = MessageLog.seq
        status = self._completed(self._comp, True, *self._completed_refs)
        self._check(status, "completedIntegratorStep", seq)
        if self._term.value:
            raise FMUTerminated(self.name, self.time, self.log.last(seq))
        return bool(self._enter.value)

    def _crossed(self) -> bool:
        """Did an event indicator change sign since the last look?"""
        z = self.get_z()[: self.nz].tolist()
        hit = any((a < 0 <= b) or (a > 0 >= b) for a, b in zip(self._zp, z))
        self._zp = z
        return hit

    def _remember_z(self) -> None:
        self._zp = self.get_z()[: self.nz].tolist()

    def _set_state(self, t: float, px) -> None:
        """Time t and the states at pointer px (None: time only) into the FMU."""
        seq = MessageLog.seq
        self.time = t
        if self._set_time(self._comp, t) > 1:
            self._check(2, "setTime", seq)
        if self.nx and px is not None and self._set_x(self._comp, px, self.nx) > 1:
            self._check(2, "setContinuousStates", seq)

    # -- one communication step ---------------------------------------------------------
    def do_step(self, t: float, h: float) -> None:
        t_end = t + h
        self.time = t
        if self._pending:
            self._handle_event("input")
        elif self.nz and self._crossed():  # an input change flipped an indicator
            self._handle_event("state")
        tol = 1e-12 * max(1.0, abs(t_end))
        if self.solver.method == "cvode":
            self._step_cvode(t_end, tol)
        else:
            self._step_fixed(t_end, h, tol)
        if self.time != t_end:  # within tolerance of it: the outputs belong to t_end
            self._set_state(t_end, self._cv.ppy if self._cv is not None else self._px)

    def _step_cvode(self, t_end: float, tol: float) -> None:
        cv = self._cv
        n, limit = 0, self.solver.max_num_steps
        while self.time < t_end - tol:
            n += 1
            if n > limit:  # CVode counts its own steps only within one call
                raise FMUStepError(f"{self.name}: CVode failed at t={self.time:.9g} s: more than "
                                   f"{limit} internal steps in one communication step "
                                   f"(solver.max_num_steps)")
            t_stop = t_end
            if self.next_event is not None and self.next_event < t_end - tol:
                t_stop = max(self.next_event, self.time)
            t_now, root = cv.advance(t_stop, self.needs_completed)
            self._set_state(t_now, cv.ppy)
            step_event = self._completed_step()
            time_event = self.next_event is not None and t_now >= self.next_event - tol
            if root or time_event or step_event:
                if root:
                    cv._rootinfo(cv.mem, cv.roots)
                self._handle_event("time" if time_event else "state" if root else "step")
        if self.nz:
            self._remember_z()

    def _step_fixed(self, t_end: float, h: float, tol: float) -> None:
        sub = self.solver.step or h
        x = self.x
        rk4 = self.solver.method == "rk4"
        while self.time < t_end - tol:
            t0 = self.time
            dt = min(sub, t_end - t0)
            if self.next_event is not None and t0 < self.next_event < t0 + dt - tol:
                dt = self.next_event - t0
            if t0 + dt > t_end - tol:
                dt = t_end - t0
            x_new = fixed_step(self._deriv, t0, x, dt, rk4)
            t1 = t_end if t_end - (t0 + dt) <= tol else t0 + dt
            if not np.all(np.isfinite(x_new[: self.nx])):
                raise self.non_finite_state(t1)
            x[:] = x_new
            self._set_state(t1, self._px)
            step_event = self._completed_step()
            state_event = bool(self.nz) and self._crossed()
            time_event = self.next_event is not None and t1 >= self.next_event - tol
            if state_event or time_event or step_event:
                self._handle_event("time" if time_event else "state" if state_event else "step")

    def _deriv(self, t: float, x: np.ndarray) -> np.ndarray:
        self._xt[:] = x
        self._set_state(t, self._pxt)
        if self.nx:
            self._check(self._get_dx(self._comp, self._pdx, self.nx), "getDerivatives", MessageLog.seq)
        return self.dx.copy()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._cv is not None:
            self._cv.free()
        try:
            self._free(self.fmu)
        except Exception:
            pass  # freeInstance failing here must not hide the run's own error


class _Deferred:
    """A port of discrete inputs of an ME FMU: in continuous-time mode a changed value is
    kept until the FMU is in event mode (`flush`)."""

    def __init__(self, port, me: MEInstance):
        self.port, self.me, self.n = port, me, port.n
        self.values = port.values
        self.last: np.ndarray | None = None  # the FMI buffer last set (exact for 64-bit values)

    def get(self):
        return self.port.get()

    def set(self) -> None:
        self.port.stage()
        if self.me._mode in ("init", "event"):
            self.flush()
        elif self.last is None or not np.array_equal(self.port.typed, self.last):
            if self not in self.me._pending:
                self.me._pending.append(self)

    def flush(self) -> None:
        self.port.push()
        self.last = self.port.typed.copy()

    def raw_calls(self, inputs: bool):
        raise Unsupported(f"{self.me.name}: discrete inputs of a Model Exchange FMU (they change "
                          f"only in event mode, set from Python)")
