"""A hand-written FMU that crashes, aborts, hangs or exits on demand, and scenarios around it.

`build_faulty_fmu` compiles tests/third_party/faulty_step.c against fmpy's FMI 2.0
headers and zips it with a hand-written modelDescription.xml as `FaultyStep.fmu`: Real
parameters fault_time and fault_kind, an input u and an output y = integral of u. From
fault_time on, its fmi2DoStep does what fault_kind says (see FAULTS). With the
environment variable FAULTY_FMU_PIDFILE set, every instance appends its process id to
that file, so that a test can check that no process outlives its run; with
FAULTY_FMU_HANGFILE set, the file is created when a hang or spin starts.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import uuid
import zipfile
from pathlib import Path

import fmpy

TESTS = Path(__file__).parent
C_SOURCE = TESTS / "third_party" / "faulty_step.c"
MODEL = "FaultyStep"
GUID = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "icp-workbench/tests/FaultyStep")) + "}"

FAULTS = {"none": 0, "segfault": 1, "abort": 2, "hang": 3, "spin": 4, "exit": 5, "getreal": 6,
          "thread": 7, "closefds": 8}

MODEL_DESCRIPTION = f"""\
<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{MODEL}" guid="{GUID}"
    description="Integrator whose doStep crashes, aborts, hangs or exits from fault_time on"
    generationTool="hand-written (icp-workbench tests)" variableNamingConvention="flat"
    numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{MODEL}" canHandleVariableCommunicationStepSize="true"/>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.001"/>
  <ModelVariables>
    <!-- 1 --><ScalarVariable name="fault_time" valueReference="0" causality="parameter"
        variability="fixed" initial="exact" description="first misbehaving communication point [s]">
      <Real start="1e30"/></ScalarVariable>
    <!-- 2 --><ScalarVariable name="fault_kind" valueReference="1" causality="parameter"
        variability="fixed" initial="exact"
        description="0 none, 1 segfault, 2 abort, 3 hang (sleeping), 4 spin, 5 exit(3), 6 getReal fails, 7 a lingering thread, 8 closes fds 3..1023">
      <Real start="0"/></ScalarVariable>
    <!-- 3 --><ScalarVariable name="u" valueReference="2" causality="input"
        variability="continuous" description="integrand">
      <Real start="0"/></ScalarVariable>
    <!-- 4 --><ScalarVariable name="y" valueReference="3" causality="output"
        variability="continuous" initial="calculated" description="integral of u">
      <Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="4" dependencies=""/></Outputs>
    <InitialUnknowns><Unknown index="4" dependencies=""/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def build_faulty_fmu(work: Path, extra_files: dict[str, str] | None = None) -> Path:
    """Compile the C source and zip it as <work>/FaultyStep.fmu (`extra_files`: more
    archive members, e.g. to make an FMU with the same behaviour but another sha256)."""
    gcc = shutil.which("gcc")
    assert gcc, "gcc is needed to build the test FMU (the README lists it as a requirement)"
    headers = Path(fmpy.__file__).parent / "c-code"
    assert (headers / "fmi2Functions.h").is_file(), f"no FMI 2.0 headers in {headers}"
    work.mkdir(parents=True, exist_ok=True)
    so = work / f"{MODEL}.so"
    res = subprocess.run([gcc, "-shared", "-fPIC", "-pthread", "-O2", "-std=c99", "-Wall", "-Werror",
                          f"-I{headers}", f'-DFAULTY_STEP_GUID="{GUID}"',
                          str(C_SOURCE), "-o", str(so)],
                         check=False, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, f"gcc failed:\n{res.stderr}"
    fmu = work / f"{MODEL}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", MODEL_DESCRIPTION)
        z.write(so, f"binaries/linux64/{MODEL}.so")
        z.write(C_SOURCE, f"sources/{C_SOURCE.name}")
        for name, text in (extra_files or {}).items():
            z.writestr(name, text)
    so.unlink()
    return fmu


def faulty_scenario(name: str, fmu: Path, kind: str = "none", fault_time: float = 1.5,
                    duration: float = 2.0, u: float = 1.0, plant_extra: str = "") -> str:
    """Two instances of the FMU in series, Good -> Crashy; Crashy (second in the stepping
    order) misbehaves as `kind` says from `fault_time` on. `plant_extra`: more plant keys."""
    return textwrap.dedent(f"""\
        name: {name}
        duration: {duration}
        seed: 1
        plant:
          communication_step: 0.001
          fmus:
            Good: {{path: {fmu}}}
            Crashy: {{path: {fmu}, parameters: {{fault_kind: {FAULTS[kind]}, fault_time: {fault_time}}}}}
          connections: [Good.y -> Crashy.u]
          inputs: {{Good.u: {u}}}
          {plant_extra}
        controller: {{type: none}}
        output: {{dir: runs}}
        """)


def write_scenario(path: Path, fmu: Path, kind: str = "none", **kw) -> Path:
    path.write_text(faulty_scenario(path.stem, fmu, kind, **kw))
    return path


# A supervised run in a process of its own, as `icpwb run` does it: exit 130 when the
# run was interrupted, 1 when it failed (argv: scenario, out dir, grace period in s).
SUPERVISED = """
import sys
from pathlib import Path
from icpwb.cosim.run.runner import RunFailed
from icpwb.cosim.config.scenario import load_scenario
from icpwb.cosim.run.supervisor import run_supervised
try:
    run_supervised(load_scenario(sys.argv[1]), Path(sys.argv[2]), grace_s=float(sys.argv[3]))
except RunFailed as exc:
    print(exc, file=sys.stderr)
    sys.exit(130 if exc.status == "interrupted" else 1)
"""


def start(args: list[str], cwd: Path, **env) -> subprocess.Popen:
    """A Python process with the tests folder on its path and extra environment."""
    full = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
                **env)
    return subprocess.Popen([sys.executable, *args], cwd=cwd, env=full, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


# ------------------------------------------------------------------ process checks
def proc_stat(pid: int | str) -> dict | None:
    """What /proc/<pid>/stat and cmdline say of a process (state, ppid, pgrp, sid, comm,
    cmd); None once it is gone (no psutil needed)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    return {"pid": int(pid), "state": fields[0], "ppid": int(fields[1]), "pgrp": int(fields[2]),
            "sid": int(fields[3]), "comm": stat[stat.index("(") + 1:stat.rindex(")")], "cmd": cmd}


def alive(pid: int) -> bool:
    """True if a process with this id exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    p = proc_stat(pid)
    return p is not None and p["state"] != "Z"


def pids_in(pidfile: Path) -> list[int]:
    return [int(x) for x in pidfile.read_text().split()] if pidfile.exists() else []


def processes_with_env(marker: str) -> list[int]:
    """Live processes whose environment holds `marker` (every descendant of a process
    started with it inherits it, wherever it was re-parented to)."""
    found = []
    needle = marker.encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            env = (entry / "environ").read_bytes()
        except OSError:
            continue
        if needle in env and alive(int(entry.name)):
            found.append(int(entry.name))
    return found


def process_tree(pid: int) -> list[int]:
    """`pid` and every process below it (from /proc), parents first: e.g. the CLI, its
    forkserver and the run."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        p = proc_stat(entry.name) if entry.name.isdigit() else None
        if p is not None:  # a process, not gone
            parents.setdefault(p["ppid"], []).append(p["pid"])
    tree, todo = [], [pid]
    while todo:
        tree.append(todo.pop(0))
        todo += parents.get(tree[-1], [])
    return tree


def _state(pid: int) -> str:
    p = proc_stat(pid)
    return "gone" if p is None else p["state"]


def freeze(pid: int, timeout: float = 30.0) -> list[int]:
    """SIGSTOP the process tree of `pid` and return it once every process in it is stopped
    (kill() only queues the signal: a process on another core runs on for a moment).
    While frozen nothing in the tree moves: no process can see another die, a run cannot
    end before the test has looked at it."""
    tree = process_tree(pid)
    for p in tree:
        os.kill(p, signal.SIGSTOP)
    assert wait_until(lambda: all(_state(p) in ("T", "Z", "X", "gone") for p in tree), timeout), \
        {p: _state(p) for p in tree}
    return tree


def thaw(tree: list[int]) -> None:
    """SIGCONT every process `freeze` stopped (those gone are skipped)."""
    for p in tree:
        try:
            os.kill(p, signal.SIGCONT)
        except ProcessLookupError:
            pass


def kill_tree(pid: int) -> None:
    """SIGKILL a process tree as a power cut would: all frozen first, so that no process sees
    another die (a run whose supervisor dies closes its file `interrupted`, by design)."""
    for p in freeze(pid):
        os.kill(p, signal.SIGKILL)


def wait_until(predicate, timeout: float, interval: float = 0.05) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def kill_all(pids) -> None:
    """Test clean-up: never leave a process behind, even when an assertion failed."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


def lines_within(stream, timeout: float):
    """The lines of a child's pipe, each awaited at most until `timeout` seconds from the
    first call: a child that stalls without writing fails the test instead of hanging it
    (a reader thread: a text pipe's buffer hides lines from select)."""
    import queue
    import threading

    lines: queue.Queue = queue.Queue()

    def pump() -> None:
        for line in stream:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + timeout
    while True:
        try:
            line = lines.get(timeout=max(deadline - time.monotonic(), 0.0))
        except queue.Empty:
            raise AssertionError(f"no line from the child within {timeout:g} s") from None
        if line is None:
            return
        yield line


def first_line(stream, timeout: float) -> str:
    """A child's first line on a pipe nothing has read yet, awaited at most `timeout` s
    (the pipe stays usable, e.g. for communicate, afterwards)."""
    import select

    if not select.select([stream], [], [], timeout)[0]:
        raise AssertionError(f"no line from the child within {timeout:g} s")
    return stream.readline()
