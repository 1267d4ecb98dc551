"""One job in a child process that the parent watches: launchers, the link, the heartbeat.

A `Child` is started by a `Launcher` and inherits two descriptors: its link, one end of a
socket pair over which it gets its job (where to run: sys.path, environment, working
folder; then a picklable function and its arguments) and sends its messages back; and
its `Heartbeat`, four float64s in shared memory that the job writes and the parent reads.
Both launchers hand over the same two descriptors, so everything above them is one code
path:

- `ForkserverLauncher` forks the child from a multiprocessing forkserver that has the
  workbench preloaded (one per process, started with the first child; a child then
  costs milliseconds). The server starts with SIGINT, SIGTERM and SIGHUP blocked, so a
  signal to the terminal's process group (Ctrl-C, `kill -- -PGID`, a hang-up) reaches
  only the parent, which stops its runs; the server and multiprocessing's resource
  tracker are ended and reaped when the parent exits (`stop_forkserver`), so none is
  left behind, alive or defunct;
- `InterpreterLauncher` starts a fresh interpreter: inside daemonic processes (Dask's
  nanny workers may not have multiprocessing children) and where there is no forkserver.

ICPWB_SUPERVISOR_START=forkserver|subprocess forces one. The child leads its own session
(a terminal's Ctrl-C reaches the parent only), the kernel sends it SIGTERM when its
parent dies (PR_SET_PDEATHSIG: the run stops and closes its file; `_orphan_watch` ends a
child that could not within ORPHAN_GRACE_S), and it ends with os._exit (FMU libraries
may crash on unload).
"""
from __future__ import annotations

import atexit
import ctypes
import json
import math
import mmap
import os
import pickle
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Protocol

import numpy as np

from icpwb.cosim.step.master import HB_OTHER
from .stopping import STOP_SIGNALS

EXIT_INTERRUPTED = 130


# ------------------------------------------------------------------ heartbeat
class Heartbeat:
    """The four float64s a job writes and its parent reads: a memfd (a temporary file
    where there is none) mapped by both. Allocated here, for every child."""

    SIZE = 4 * 8

    def __init__(self) -> None:
        if hasattr(os, "memfd_create"):
            self.fd: int | None = os.memfd_create("icpwb-heartbeat", 0)
        else:
            with tempfile.TemporaryFile() as tmp:
                self.fd = os.dup(tmp.fileno())
        os.ftruncate(self.fd, self.SIZE)
        self._map = mmap.mmap(self.fd, self.SIZE)
        self._values = np.frombuffer(self._map, dtype=np.float64)
        self._values[:] = (0.0, HB_OTHER, 0.0, 0.0)

    @classmethod
    def attach(cls, fd: int) -> np.ndarray:
        """The child's writable view of the heartbeat behind `fd` (which it closes)."""
        view = np.frombuffer(mmap.mmap(fd, cls.SIZE), dtype=np.float64)
        os.close(fd)
        return view

    def read(self) -> tuple[float, float, float, float]:
        return tuple(float(x) for x in self._values)

    def handed_over(self) -> None:
        """The child has its own descriptor: the parent's goes."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def close(self) -> None:
        self.handed_over()
        if self._values is not None:
            self._values = None  # the only view: the map can close
            self._map.close()


# ------------------------------------------------------------------ launchers
class Process(Protocol):
    """A started child process, as a launcher hands it back."""

    pid: int

    def poll(self) -> int | None:
        """The exit code (negative: the signal) once the process has exited."""

    def wait(self, timeout: float | None) -> None:
        """Wait up to `timeout` s (None: for ever) for the process to exit."""

    def close(self) -> None:
        """Free what the launcher keeps for an exited process."""


class Launcher(Protocol):
    """Starts `_child` in a new process that inherits the link and the heartbeat
    descriptors; `env`: the environment it starts with."""

    def start(self, link_fd: int, heartbeat_fd: int, env: dict, name: str) -> Process:
        ...


class _FdForChild:
    """A descriptor for a forkserver child: it travels through the server as
    multiprocessing's own pipes do."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self):
        from multiprocessing import reduction

        return (_inherited_fd, (reduction.DupFd(self.fd),))


def _inherited_fd(dup) -> int:
    return dup.detach()


class _ForkedProcess:
    """A forkserver child. multiprocessing learns its exit from the server, and gives 255
    at once for every child when the server dies; such a child runs on (stopping on its
    death signal, closing its file), so a pidfd tells when it has really exited."""

    def __init__(self, proc) -> None:
        self.proc, self.pid = proc, proc.pid
        try:
            self._pidfd: int | None = os.pidfd_open(proc.pid)
        except (AttributeError, OSError):  # no pidfds here, or it has exited already
            self._pidfd = None

    def _still_running(self, timeout: float | None = 0.0) -> bool:
        """Whether it has not exited within `timeout` s (None: wait for its exit)."""
        if self._pidfd is None:
            return False
        poller = select.poll()  # not select(): a batch may hold descriptors past 1024
        poller.register(self._pidfd, select.POLLIN)
        return not poller.poll(None if timeout is None else int(math.ceil(timeout * 1000)))

    def poll(self) -> int | None:
        code = self.proc.exitcode
        return None if code is not None and self._still_running() else code

    def wait(self, timeout: float | None) -> None:
        t0 = time.monotonic()
        self.proc.join(timeout)
        if self.proc.exitcode is not None:  # from the server: also when it died
            self._still_running(None if timeout is None else
                                max(0.0, timeout - (time.monotonic() - t0)))

    def close(self) -> None:
        if self.proc.exitcode is not None:
            self.proc.close()
        if self._pidfd is not None:
            os.close(self._pidfd)
            self._pidfd = None


# What a run imports, loaded once in the forkserver (never "__main__": a user script stays unrun).
_PRELOAD = ["icpwb.cosim.run.process", "icpwb.cosim.run.supervisor", "icpwb.cosim.run.runner",
            "icpwb.cosim.config.plant", "icpwb.models_fmu.build", "fmpy.fmi2"]


class ForkserverLauncher:
    """Children forked by a forkserver with the workbench and its own plug-ins preloaded."""

    _lock = threading.Lock()
    _context = None

    @classmethod
    def context(cls):
        with cls._lock:
            if cls._context is None:
                import multiprocessing as mp
                from multiprocessing import spawn

                from icpwb.cosim.plugins import own_plugin_modules

                ctx = mp.get_context("forkserver")
                atexit.register(stop_forkserver)
                # The workbench's own controllers and learners too (about 0.6 s of imports):
                # once per forkserver instead of once per run of a sweep.
                ctx.set_forkserver_preload(_PRELOAD + own_plugin_modules())
                if not getattr(spawn.get_preparation_data, "icpwb", False):
                    original = spawn.get_preparation_data

                    def preparation_data(name):
                        """Our children need nothing of the parent's __main__: they do not
                        re-import it (a script without a main guard would run again)."""
                        data = original(name)
                        if name.startswith("icpwb-"):
                            data.pop("init_main_from_path", None)
                            data.pop("init_main_from_name", None)
                        return data

                    preparation_data.icpwb = True
                    spawn.get_preparation_data = preparation_data
                cls._context = ctx
            return cls._context

    def start(self, link_fd: int, heartbeat_fd: int, env: dict, name: str) -> Process:
        # `env` reaches the child over the link: it is forked with the server's.
        proc = self.context().Process(target=_forked_entry, name=f"icpwb-{name}", daemon=False,
                                      args=(_FdForChild(link_fd), _FdForChild(heartbeat_fd)))
        # The server and the resource tracker, when this start launches them, inherit
        # this thread's signal mask: blocked, a group's Ctrl-C cannot kill the server
        # while it preloads (its runs would fail with "EOFError"), nor a group's SIGTERM
        # later (multiprocessing then gives its running children exit code 255 at once).
        # Its children unblock them (`_detach`).
        from multiprocessing import resource_tracker

        previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            # Launching the tracker unblocks SIGINT and SIGTERM afterwards: first, then
            # block again for the server.
            resource_tracker.ensure_running()
            signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
            proc.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        return _ForkedProcess(proc)


def _reap(pid: int, timeout_s: float) -> None:
    """Wait up to `timeout_s` for our child `pid` to exit, SIGKILL it after that; reaped."""
    deadline = time.monotonic() + timeout_s
    try:
        while os.waitpid(pid, os.WNOHANG)[0] == 0:
            if time.monotonic() >= deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return
            time.sleep(0.005)
    except (ChildProcessError, ProcessLookupError):  # reaped already
        pass


def stop_forkserver(timeout_s: float = 5.0) -> None:
    """End and reap this process's forkserver, then multiprocessing's resource tracker
    (each ends at the EOF of its pipe from us; SIGKILLed if not within `timeout_s`).
    Registered at exit with the first forkserver context: a helper that outlived us
    would be re-parented and sit defunct until init reaps it. A later child starts
    a new server."""
    from multiprocessing import forkserver, resource_tracker, util

    server = getattr(forkserver, "_forkserver", None)
    if server is not None and getattr(server, "_forkserver_pid", None) is not None:
        with server._lock:
            pid, alive = server._forkserver_pid, server._forkserver_alive_fd
            address = server._forkserver_address
            server._forkserver_pid = server._forkserver_alive_fd = None
            server._forkserver_address = None
            if alive is not None:
                os.close(alive)
            _reap(pid, timeout_s)
            if address and not util.is_abstract_socket_namespace(address):
                try:
                    os.unlink(address)
                except OSError:
                    pass
    tracker = getattr(resource_tracker, "_resource_tracker", None)
    if tracker is not None and getattr(tracker, "_fd", None) is not None:
        with tracker._lock:
            fd, pid = tracker._fd, tracker._pid
            tracker._fd = tracker._pid = None
            if fd is not None:
                os.close(fd)
            if pid is not None:
                _reap(pid, timeout_s)


class _Interpreter:
    def __init__(self, popen: subprocess.Popen) -> None:
        self.popen, self.pid = popen, popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    def wait(self, timeout: float | None) -> None:
        try:
            self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            pass

    def close(self) -> None:
        pass


# Reads where it runs first: that sys.path may be what makes the workbench importable.
_BOOT = ("import sys; from multiprocessing.connection import Connection; "
         "link = Connection(int(sys.argv[1])); where = link.recv(); sys.path[:] = where['sys_path']; "
         "from icpwb.cosim.run.process import _child; "
         "_child(where, link, int(sys.argv[2]), int(sys.argv[3]))")


class InterpreterLauncher:
    """Each child a fresh interpreter (seconds more a child than the forkserver's)."""

    def start(self, link_fd: int, heartbeat_fd: int, env: dict, name: str) -> Process:
        popen = subprocess.Popen([sys.executable, "-c", _BOOT, str(link_fd), str(heartbeat_fd),
                                  str(os.getpid())], stdin=subprocess.DEVNULL,
                                 pass_fds=(link_fd, heartbeat_fd), start_new_session=True, env=env)
        return _Interpreter(popen)


def start_method() -> str:
    """'forkserver', or 'subprocess' inside daemonic processes and where there is no
    forkserver; ICPWB_SUPERVISOR_START forces one."""
    import multiprocessing as mp

    forced = os.environ.get("ICPWB_SUPERVISOR_START")
    if forced in ("forkserver", "subprocess"):
        return forced
    if "forkserver" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return "subprocess"
    return "forkserver"


def launcher() -> Launcher:
    """The launcher for this process (see `start_method`)."""
    return ForkserverLauncher() if start_method() == "forkserver" else InterpreterLauncher()


# ------------------------------------------------------------------ parent side
class Child:
    """`target(job, link, heartbeat)` run in a child process: its link, its heartbeat,
    its exit status. `target` is pickled by reference (a module-level function);
    `env`: extra environment variables for the child."""

    def __init__(self, target: Callable, job: dict, env: dict | None = None,
                 how: Launcher | None = None) -> None:
        where = {"sys_path": list(sys.path), "env": dict(os.environ, **(env or {})),
                 "cwd": os.getcwd(), "supervisor": os.getpid()}
        self.heartbeat = Heartbeat()
        ours, theirs = socket.socketpair()
        self.link: Connection | None = Connection(ours.detach())
        self.messages: list[tuple] = []
        self.eof = False
        self.returncode: int | None = None
        try:
            self.process = (how or launcher()).start(theirs.fileno(), self.heartbeat.fd,
                                                     where["env"], target.__name__.strip("_"))
        except BaseException:
            self.link.close()
            self.heartbeat.close()
            raise
        finally:
            theirs.close()
            self.heartbeat.handed_over()
        self.pid = self.process.pid
        try:
            self.link.send(where)
            self.link.send((target, job))
        except OSError:
            pass  # the child died at once: its exit status tells

    def read(self, timeout: float) -> None:
        """Wait up to `timeout` for messages from the child (or for its end)."""
        if self.eof:
            time.sleep(timeout)
            return
        wait([self.link], timeout)
        while not self.eof:
            try:
                if not self.link.poll():
                    break
                self.messages.append(self.link.recv())
            except (EOFError, OSError):
                self.eof = True
            except Exception as exc:  # a message that cannot be unpickled
                self.messages.append(("error", type(exc).__name__, f"bad message from the run: {exc}"))

    def exited(self) -> bool:
        if self.returncode is None:
            self.returncode = self.process.poll()
        return self.returncode is not None

    def send_signal(self, signum: int) -> None:
        if not self.exited():
            try:
                os.kill(self.pid, signum)
            except ProcessLookupError:
                pass

    def kill_group(self) -> None:
        """SIGKILL the child and whatever it started (it leads its own process group)."""
        try:
            os.killpg(self.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):  # not yet its own group
            try:
                os.kill(self.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    def finish(self, timeout: float = 10.0, drain_s: float = 1.0) -> int:
        """Wait for the child's exit (killing it after `timeout`), kill what is left of
        its process group, read the rest of its messages; returns its exit code."""
        self.process.wait(timeout)
        if not self.exited():
            self.kill_group()
            self.process.wait(None)
            self.exited()
        try:  # grandchildren an FMU may have started
            os.killpg(self.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        deadline = time.monotonic() + drain_s
        while not self.eof and time.monotonic() < deadline:
            self.read(0.05)
            if not self.link.poll():
                break
        return self.returncode

    def close(self) -> None:
        if not self.exited():
            self.kill_group()
            self.process.wait(10)
        if self.link is not None:
            self.link.close()
            self.link = None
        self.process.close()
        self.heartbeat.close()


# ------------------------------------------------------------------ child side
def send(link: Connection, message: tuple) -> None:
    """Send a message to the parent; what does not pickle goes as JSON with str() leaves."""
    try:
        link.send(message)
    except (pickle.PicklingError, TypeError, AttributeError):
        link.send(json.loads(json.dumps(message, default=str)))


def _forked_entry(link: int, heartbeat: int) -> None:
    """Entry of a child forked by the forkserver."""
    import gc
    from multiprocessing import forkserver

    gc.freeze()  # the preloaded modules' objects: a full collection skips them (no COW faults)

    # Every forkserver child inherits the write end of the pipe whose EOF tells the
    # server that the parent is gone; a hung child holding it would keep the server,
    # and so itself (PR_SET_PDEATHSIG), alive after the parent died.
    alive = getattr(forkserver._forkserver, "_forkserver_alive_fd", None)
    if alive is not None:
        try:
            os.close(alive)
        except OSError:
            pass
        forkserver._forkserver._forkserver_alive_fd = None
    conn = Connection(link)
    _child(conn.recv(), conn, heartbeat, os.getppid())


ORPHAN_GRACE_S = 2.0  # a run whose supervisor died stops cleanly within this, or is ended
_PARENT: int | None = None  # in a child: the process that started it
_SUPERVISOR: int | None = None  # in a child: the process that watches it (the same, or not)
_ORPHANED = False  # in a child: its supervisor's end of the link has closed


def parent_gone() -> bool:
    """In a supervised child: True once the process that started it, or its supervisor
    (the forkserver's parent), has died."""
    return _PARENT is not None and (_ORPHANED or os.getppid() != _PARENT)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie is dead
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def parent_death() -> str | None:
    """In a supervised child whose parent has died, which one: 'its supervisor', or 'its
    forkserver' when the supervisor lives on; None while the parent lives."""
    if not parent_gone():
        return None
    if _ORPHANED:  # the supervisor's end of the link closed
        return "its supervisor"
    if _SUPERVISOR not in (None, _PARENT) and _running(_SUPERVISOR):
        return "its forkserver"
    return "its supervisor"


def _hung_up(fd: int) -> bool:
    """True once the other end of the link socket `fd` is closed: the supervisor died. A
    forked child's parent is the forkserver, which outlives the supervisor by its own
    interpreter's teardown (seconds on a loaded machine): the link tells at once."""
    poller = select.poll()
    poller.register(fd, getattr(select, "POLLRDHUP", 0))  # POLLHUP is always reported
    return any(ev & (select.POLLHUP | getattr(select, "POLLRDHUP", 0)) for _, ev in poller.poll(0))


def _detach(parent_pid: int, link_fd: int) -> None:
    """Own session (a terminal's Ctrl-C reaches the parent only), and SIGTERM when the
    parent goes away (the one that started us, or the forkserver, which exits with it):
    the run stops at once and closes its file as a SIGTERM'd run does. A run that cannot
    stop (an FMU call that never returns) is ended ORPHAN_GRACE_S later by `_orphan_watch`."""
    try:
        os.setsid()
    except OSError:  # already a session leader (the interpreter launcher does it)
        pass
    # Forked by a server that blocks them: a run stops on a forwarded signal. One sent
    # to the parent's group before the setsid above is delivered now, as it would be.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_PDEATHSIG = 1
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before we could ask
        os._exit(EXIT_INTERRUPTED)
    global _PARENT
    _PARENT = parent_pid
    _orphan_watch(parent_pid, link_fd)


def _orphan_watch(parent_pid: int, link_fd: int, grace_s: float = ORPHAN_GRACE_S) -> None:
    """A daemon thread that ends this process grace_s after its parent or its supervisor
    is gone (the SIGTERM of the parent's death asks the run to stop first; ctypes
    releases the GIL, so this runs while an FMU call hangs)."""
    def watch() -> None:
        global _ORPHANED
        while os.getppid() == parent_pid and not _hung_up(link_fd):
            time.sleep(0.05)
        _ORPHANED = _hung_up(link_fd)  # else the parent (a forkserver) died, not the supervisor
        if os.getppid() == parent_pid or not sys.platform.startswith("linux"):
            os.kill(os.getpid(), signal.SIGTERM)  # no death signal (yet): ask as it would
        time.sleep(grace_s)
        os._exit(EXIT_INTERRUPTED)

    threading.Thread(target=watch, name="icpwb-orphan-watch", daemon=True).start()


def _child(where: dict, link: Connection, heartbeat_fd: int, parent_pid: int) -> None:
    """The child process: one job, its outcome sent back, then os._exit."""
    global _SUPERVISOR
    _SUPERVISOR = where.get("supervisor")
    _detach(parent_pid, link.fileno())
    os.set_inheritable(link.fileno(), False)  # not for the FMUs' own children
    hb = Heartbeat.attach(heartbeat_fd)
    sys.path[:] = where["sys_path"]
    if os.environ != where["env"]:  # a forkserver child has the server's environment
        os.environ.clear()
        os.environ.update(where["env"])
    if where["cwd"] and os.getcwd() != where["cwd"]:
        os.chdir(where["cwd"])
    code = 0
    try:
        target, job = link.recv()
        target(job, link, hb)
    except BaseException as exc:  # noqa: BLE001 - everything goes back to the parent
        code = 1
        try:
            text = f"{type(exc).__name__}: {exc}".splitlines()[0] if str(exc) else type(exc).__name__
            link.send(("error", type(exc).__name__, text))
        except Exception:
            pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    os._exit(code)  # no interpreter teardown: FMU libraries may crash on unload
