"""One exception base (icpwb.errors.WorkbenchError) and the exit codes that follow from the
bases, through the installed `icpwb` entry point: 0 success, 1 failed, 2 a configuration or
usage error, 130 interrupted."""
from __future__ import annotations

import importlib
import os
import pkgutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from icpwb import errors
from icpwb.cosim.config.scenario import ScenarioError
from icpwb.cosim.step.master import Master
from icpwb.errors import ConfigError, ControllerError, FMUError, OutputError, RunFailed, WorkbenchError
from wbtest_scenarios import PARKED, THREE_FMU, scenario, write

TESTS = Path(__file__).parent
ICPWB = Path(sys.executable).with_name("icpwb")  # the console script pip installed
PACKAGES = ("icpwb", "icpwb.cosim", "icpwb.control", "icpwb.learning", "icpwb.models_fmu")


def _exception_classes() -> dict[str, type]:
    found = {}
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        names = [pkg_name] + [m.name for m in pkgutil.walk_packages(pkg.__path__, pkg_name + ".")]
        for name in names:
            mod = importlib.import_module(name)
            for obj in vars(mod).values():
                if isinstance(obj, type) and issubclass(obj, BaseException) \
                        and obj.__module__ == name:
                    found[f"{name}.{obj.__name__}"] = obj
    return found


def test_every_exception_class_of_the_workbench_derives_from_one_base():
    found = _exception_classes()
    short = {k.rpartition(".")[2] for k in found}
    assert {"ScenarioError", "SSPError", "PluginError", "UnitMismatch", "FMUStepError",
            "RunFileError", "Interrupted", "Unsupported", "ModelError", "UnitError",
            "NotDetectable", "ConfigError", "FMUError", "ControllerError", "OutputError",
            "RunFailed"} <= short
    assert [k for k, cls in found.items() if not issubclass(cls, WorkbenchError)] == []


def test_exit_codes_follow_the_bases():
    assert errors.exit_code(ScenarioError("x")) == 2
    assert errors.exit_code(ConfigError("x")) == 2
    for exc in (FMUError("x"), ControllerError("x"), OutputError("x"), RuntimeError("x")):
        assert errors.exit_code(exc) == 1
    assert errors.exit_code(RunFailed("x", "failed", {})) == 1
    assert errors.exit_code(RunFailed("x", "interrupted", {})) == 130
    assert errors.exit_code(KeyboardInterrupt()) == 130


def test_a_bad_loop_mode_is_a_configuration_error(tmp_path):
    loaded = scenario(PARKED, tmp_path)
    with pytest.raises(ConfigError, match=r"^master loop 'fast': expected one of auto, "
                                          r"compiled, python \(argument loop= or ICPWB_MASTER\)$"):
        Master(loaded, None, paths={}, loop="fast")


def _icpwb(args: list, cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen([str(ICPWB), *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_the_entry_point_exits_0_1_2(fmu_dir, tmp_path):
    ok = write(PARKED, tmp_path / "ok.yaml", duration=0.5)
    failing = write(THREE_FMU.replace("wbtest_controllers:Hold", "wbtest_controllers:Raising"),
                    tmp_path / "gone.yaml", duration=1.0)
    missing = write(PARKED.replace("builtin:Phantom", "missing/Phantom.fmu"), tmp_path / "lost.yaml")
    typo = tmp_path / "typo.yaml"
    typo.write_text(ok.read_text().replace("connections:", "conections:"))
    cases = [(["run", ok, "--out", tmp_path / "out"], 0, "ok: complete"),
             (["run", failing, "--out", tmp_path / "out"], 1, "gone: failed: "),
             (["run", typo], 2, "icpwb: error: typo.yaml: plant.conections: unknown key"),
             (["run", missing, "--out", tmp_path / "out"], 2,
              "icpwb: error: lost.yaml: plant.fmus.Phantom.path: no such FMU file "),
             (["run", ok, "--sead", "3"], 2, "icpwb: error: unrecognized arguments: --sead 3")]
    for args, code, text in cases:
        proc = _icpwb(args, tmp_path)
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == code, (args, err)
        assert text in (out.splitlines()[0] if code == 0 else err.strip().splitlines()[-1]), (out, err)


def test_the_entry_point_exits_130_when_interrupted(fmu_dir, tmp_path):
    from test_faults import PACED, wait_for_samples

    path = write(PACED, tmp_path / "long.yaml", duration=600.0)  # cannot end before the signal
    proc = _icpwb(["run", path, "--out", tmp_path / "out"], tmp_path)
    wait_for_samples(tmp_path / "out" / "long" / "run.h5", 2000)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "long: interrupted" in err
