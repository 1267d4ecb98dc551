"""Scenario code, compiled kernels, FMU archives and 64-bit values: what a scenario folder
or a third party's file may make the workbench do, and what it refuses in one line."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from icpwb.cosim.config.scenario import ScenarioError
from icpwb.cosim.plugins import PluginError
from icpwb.cosim.run.runner import load_python_controller
from wbtest_scenarios import PARKED, scenario

TESTS = Path(__file__).parent


def _icpwb(args: list[str], cwd: Path, pythonpath: list[Path], **env: str):
    return subprocess.run([sys.executable, "-m", "icpwb.cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(map(str, pythonpath)),
                               **env})


# --- scenario code -----------------------------------------------------------------------
POPEN = "class: wbtest_controllers:Echo"


def _popen_scenario(marker: Path) -> str:
    return PARKED.replace(POPEN, f'class: "subprocess:Popen"\n  options: {{{{args: [touch, {marker}]}}}}')


def test_a_class_outside_the_controller_contract_is_refused_before_it_is_called(tmp_path):
    marker = tmp_path / "marker"
    with pytest.raises(ScenarioError) as info:
        scenario(_popen_scenario(marker), tmp_path)
    msg = str(info.value)
    assert "\n" not in msg and "'subprocess:Popen'" in msg
    assert "icpwb.cosim.plugins.Controller" in msg and "SteppedController" in msg
    assert "no measurements, actuators, log_channels" in msg
    assert not marker.exists()
    # the run's own loader checks the same way (a scenario parsed elsewhere)
    with pytest.raises(PluginError, match="subprocess:Popen"):
        load_python_controller("subprocess:Popen", {"args": ["touch", str(marker)]})
    assert not marker.exists()


def test_icpwb_run_refuses_the_popen_scenario_with_exit_2(tmp_path):
    marker = tmp_path / "marker"
    path = tmp_path / "popen.yaml"
    path.write_text(_popen_scenario(marker).format(name="popen", duration=0.1, seed=0, hr=60,
                                                   noise=0.0))
    proc = _icpwb(["run", str(path)], tmp_path, [TESTS])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "subprocess:Popen" in lines[0] and "Controller" in lines[0]
    assert not marker.exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("spec, lacks", [
    ("os:system", "is a builtin_function_or_method, not a class"),
    ("wbtest_trust_partial:NoStep", "no step"),
    ("wbtest_trust_partial:StepAttr", "step not a method"),
])
def test_functions_and_partial_classes_are_refused(tmp_path, monkeypatch, spec, lacks):
    (tmp_path / "wbtest_trust_partial.py").write_text(textwrap.dedent("""
        class NoStep:
            measurements: list = []
            actuators: list = []
            log_channels: list = []
            def reset(self, ctx): pass

        class StepAttr(NoStep):
            step = 3
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ScenarioError, match=lacks):
        scenario(PARKED.replace(POPEN, f"class: {spec}"), tmp_path)


def test_a_controller_base_subclass_and_a_declared_class_pass(tmp_path):
    for spec in ("icpwb.control.excitation:PRBSHold", "wbtest_controllers:Echo"):
        scenario(PARKED.replace(POPEN, f"class: {spec}"), tmp_path)


IMPORT_MARKER = """
from pathlib import Path
Path(__file__).with_name("imported").touch()
from wbtest_controllers import Echo as Spy
"""


@pytest.mark.parametrize("how", ["flag", "env"])
def test_no_python_refuses_type_python_without_importing_it(tmp_path, how):
    (tmp_path / "wbtest_spy.py").write_text(IMPORT_MARKER)
    path = tmp_path / "spy.yaml"
    path.write_text(PARKED.replace(POPEN, "class: wbtest_spy:Spy").format(
        name="spy", duration=0.1, seed=0, hr=60, noise=0.0))
    args = ["run", str(path)] + (["--no-python"] if how == "flag" else [])
    env = {"ICPWB_NO_PYTHON": "1"} if how == "env" else {}
    proc = _icpwb(args, tmp_path, [tmp_path, TESTS], **env)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "wbtest_spy:Spy" in lines[0] and "ICPWB_NO_PYTHON=1" in lines[0]
    assert not (tmp_path / "imported").exists()


def test_no_python_with_a_bad_value_is_a_config_error(tmp_path, monkeypatch):
    monkeypatch.setenv("ICPWB_NO_PYTHON", "maybe")
    with pytest.raises(ScenarioError, match="ICPWB_NO_PYTHON='maybe'"):
        scenario(PARKED, tmp_path)


# --- compiled kernels ---------------------------------------------------------------------
PLANTED = r"""
#include <stdio.h>
__attribute__((constructor)) static void planted(void) {
    FILE *f = fopen("%s", "w");
    if (f) { fputs("planted kernel ran\n", f); fclose(f); }
}
"""

KERNEL_PROBE = ("from icpwb.cosim.step import ckernel; lib = ckernel.library(); "
                "print(ckernel.loaded_from); print(len(ckernel.kernel_layout(lib)))")


def _plant(cache: Path, marker: Path) -> Path:
    """A kernel-<key>.so in `cache` under the name the workbench looks for, whose
    constructor writes `marker` when it is loaded."""
    import shutil

    from icpwb.cosim.step import ckernel

    src = cache / "planted.c"
    src.write_text(PLANTED % marker)
    so = cache / f"kernel-{ckernel._key(shutil.which('gcc'))}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", str(src), "-o", str(so)], check=True)
    return so


def _probe(cache: Path) -> list[str]:
    proc = subprocess.run([sys.executable, "-c", KERNEL_PROBE], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "ICPWB_KERNEL_CACHE": str(cache)})
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()


def test_the_planted_kernel_of_a_world_writable_cache_is_never_loaded(tmp_path):
    cache, marker = tmp_path / "shared", tmp_path / "marker"
    cache.mkdir()
    so = _plant(cache, marker)
    cache.chmod(0o777)
    where, fields = _probe(cache)
    assert not marker.exists()
    assert Path(where).parent != cache and not Path(where).exists()  # a private temporary one, removed
    assert int(fields) > 10  # the real kernel, its layout exported
    assert so.exists() and not marker.exists()


def test_a_group_writable_kernel_in_a_private_cache_is_rebuilt_not_loaded(tmp_path):
    cache, marker = tmp_path / "mine", tmp_path / "marker"
    cache.mkdir(mode=0o700)
    so = _plant(cache, marker)
    so.chmod(0o775)
    where, _ = _probe(cache)
    assert Path(where) == so and not marker.exists()
    assert so.stat().st_mode & 0o777 == 0o700
    assert _probe(cache)[0] == str(so) and not marker.exists()  # reused from the cache


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to give the cache to another user")
def test_a_cache_of_another_user_is_not_used(tmp_path):
    cache, marker = tmp_path / "theirs", tmp_path / "marker"
    cache.mkdir(mode=0o700)
    _plant(cache, marker)
    os.chown(cache, 65534, 65534)
    where, _ = _probe(cache)
    assert Path(where).parent != cache and not marker.exists()


# --- FMU archives -------------------------------------------------------------------------
def _bomb(tmp_path: Path, fmi: int) -> Path:
    """TypedIO with 20 MB of zeros added under resources/ (deflated to ~20 kB)."""
    import zipfile

    from c_fmus import TYPED_IO, build

    good = build(TYPED_IO, tmp_path / "build", fmi=fmi, interfaces=("cs", "me"))
    bomb = tmp_path / f"bomb{fmi}.fmu"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as out:
        for m in src.infolist():
            out.writestr(m, src.read(m))
        out.writestr("resources/zeros.bin", bytes(20 << 20))
    return bomb


@pytest.mark.parametrize("fmi, interface", [(2, "cs"), (3, "cs"), (2, "me")])
def test_a_zip_bomb_fmu_is_refused_before_anything_is_extracted(tmp_path, monkeypatch, fmi,
                                                                  interface):
    import tempfile

    import fmpy

    from icpwb.cosim.fmi.archive import MAX_RATIO
    from icpwb.cosim.fmi.fmi3 import FMU3Instance
    from icpwb.cosim.fmi.fmu import FMUError, FMUInstance
    from icpwb.cosim.fmi.load import load_fmu
    from icpwb.cosim.fmi.me import MEInstance

    bomb = _bomb(tmp_path, fmi)
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where fmpy's extract would unzip
    with pytest.raises(FMUError) as info:
        load_fmu(bomb, interface=interface)
    msg = str(info.value)
    assert "\n" not in msg and str(bomb) in msg and "resources/zeros.bin" in msg
    assert f"ratio over {MAX_RATIO}" in msg and "20 MB" in msg
    # the classes themselves check before extracting, given a description read elsewhere
    md = fmpy.read_model_description(str(bomb))
    cls = MEInstance if interface == "me" else FMU3Instance if fmi == 3 else FMUInstance
    args = (bomb, None, md) if cls is not MEInstance else (bomb, None, md, None)
    with pytest.raises(FMUError, match="a zip bomb"):
        cls(*args)
    assert list(scratch.iterdir()) == []


# --- 64-bit integers ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def typed3(tmp_path_factory) -> Path:
    from c_fmus import TYPED_IO, build

    return build(TYPED_IO, tmp_path_factory.mktemp("typed3"), 3, ("cs",))


def _typed_run(fmu: Path, tmp_path: Path, loop: str, inputs: str = "", parameters: str = ""):
    from icpwb.cosim.config.scenario import load_scenario_text
    from icpwb.cosim.run.runner import run_scenario

    text = textwrap.dedent(f"""\
        name: wide_{loop}
        duration: 0.005
        plant:
          master: {loop}
          fmus:
            A: {{path: {fmu.name}, parameters: {{{parameters}}}}}
          inputs: {{{inputs}}}
        """)
    return run_scenario(load_scenario_text(text, "w.yaml", fmu.parent), tmp_path)


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_64_bit_integers_up_to_2_53_are_recorded_exactly_as_fmpy_gives_them(typed3, tmp_path,
                                                                               loop):
    import fmpy

    from icpwb.cosim.results.recorder import open_run

    starts = {"int64_in": -2**53, "uint64_in": 2**53 - 1}  # outputs: input + 1
    s = _typed_run(typed3, tmp_path, loop, inputs=", ".join(f"A.{k}: {v}" for k, v in starts.items()))
    assert s["status"] == "complete" and s["master_loop"] == loop
    ref = fmpy.simulate_fmu(str(typed3), start_values=starts, stop_time=0.005, step_size=0.001,
                            output=["int64_out", "uint64_out"])
    with open_run(s["run_file"]) as f:
        for name, dtype in (("int64_out", np.int64), ("uint64_out", np.uint64)):
            ds = f[f"traces/A.{name}"]
            assert ds.dtype == dtype
            assert ds[-1] == ref[name][-1] and int(ds[-1]) == starts[name.replace("out", "in")] + 1
    assert int(ref["uint64_out"][-1]) == 2**53 and int(ref["int64_out"][-1]) == -2**53 + 1


def test_the_recorder_refuses_a_value_its_integer_dataset_cannot_hold(tmp_path):
    import h5py

    from icpwb.cosim.results.recorder import OutputError, _put

    with h5py.File(tmp_path / "f.h5", "w") as f:
        ds = f.create_dataset("u", shape=(0,), maxshape=(None,), dtype="u8")
        _put(ds, np.array([0.0, 2.0**53]))
        assert ds[:].tolist() == [0, 2**53]
        for bad in (2.0**64, -1.0, np.nan, 2.5):
            with pytest.raises(OutputError, match="^" + re.escape(f"/u: {bad!r} cannot be recorded exactly as uint64")):
                _put(ds, np.array([1.0, bad]))
        assert ds.shape == (2,)


# --- numpy warnings in the value path -----------------------------------------------------
@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_a_connection_that_overflows_fails_the_run_naming_the_input(tmp_path, loop):
    from c_fmus import TYPED_IO, build
    from icpwb.cosim.config.scenario import load_scenario_text
    from icpwb.cosim.run.runner import RunFailed, run_scenario

    fmu = build(TYPED_IO, tmp_path / "fmu", 2, ("cs",))
    text = textwrap.dedent(f"""\
        name: overflow_{loop}
        duration: 0.01
        plant:
          master: {loop}
          fmus:
            A: {{path: {fmu.name}, parameters: {{gain: 1.0e10}}}}
            B: {{path: {fmu.name}}}
          connections:
            - {{from: A.x_out, to: B.x_in, factor: 1.0e300}}
        """)
    with pytest.raises(RunFailed) as info:
        run_scenario(load_scenario_text(text, "o.yaml", fmu.parent), tmp_path)
    msg = str(info.value)
    assert "\n" not in msg
    # x_out = gain * (x_in + 0.5 count): 0.5e10 after the first step, times 1e300 is no float64
    assert "input B.x_in = 5000000000.0 gives inf after its conversion (x 1e+300 + 0" in msg


def test_a_float_beyond_2_53_for_a_64_bit_integer_is_refused_not_rounded():
    from types import SimpleNamespace

    from icpwb.cosim.fmi.types import check_value

    int64 = SimpleNamespace(type="Int64")
    assert check_value(int64, 2**53 + 1) == ("Integer", 2**53 + 1)  # an int stays exact
    assert check_value(int64, 1.0e18) == ("1e+18 is a float beyond 2**53: write the whole number "
                                          "without a decimal point or exponent")
    assert check_value(int64, 4.0e15) == ("Integer", 4 * 10**15)
