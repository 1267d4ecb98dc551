"""The Modelica Reference FMUs as test parts, run by the master and checked against fmpy.

The FMUs under tests/data/reference_fmus/ are the Modelica Association's own
(https://github.com/modelica/Reference-FMUs, 2-Clause BSD), built from the commit in
PROVENANCE by scripts/build_reference_fmus.sh: no one here wrote them, so they test the
master's reading of the standard, not the tests' own reading of it.

- Feedthrough (FMI 3 and FMI 2 CS) copies every input to its output. Every integer type
  at its extreme gives fmpy's values exactly, in its own HDF5 dtype (the 64-bit ones at
  +-2**53 here; at their extremes and 2**53 + 1 in tests/test_int64_exact.py).
- Stair (FMI 2 CS) asks to terminate at 9 s (fmi2Discard with fmi2Terminated): the run
  ends `complete` there, with fmpy's trace.
- The parameter-resetting FMU (20-sim's way: every value reset in fmi2SetupExperiment)
  is tests/third_party/reset_setup.c, checked against fmpy in tests/test_fmi_sequence.py.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

from icpwb.cosim.fmi.check import check_fmu
from icpwb.cosim.results.recorder import open_run, run_info
from icpwb.cosim.run.runner import run_scenario
from wbtest_scenarios import one_fmu_plant

DATA = Path(__file__).parent / "data" / "reference_fmus"
FEED3, FEED2 = DATA / "fmi3" / "Feedthrough.fmu", DATA / "fmi2" / "Feedthrough.fmu"
STAIR2 = DATA / "fmi2" / "Stair.fmu"
LOOPS = ("python", "compiled")
STEP = 0.1  # Feedthrough's fixedInternalStepSize (FMI 3); Stair's DefaultExperiment stepSize is 0.2

# Each integer type at its extreme; the 64-bit ones at +-2**53 (their extremes: test_int64_exact.py).
EDGE3 = {"Int8_input": -128, "UInt8_input": 255, "Int16_input": -32768, "UInt16_input": 65535,
         "Int32_input": -2**31, "UInt32_input": 2**32 - 1, "Int64_input": -2**53,
         "UInt64_input": 2**53, "Boolean_input": True, "Enumeration_input": 2,
         "Float64_continuous_input": 0.1, "Float32_continuous_input": 0.1,
         "Float64_discrete_input": -1e300}
EDGE2 = {"Int32_input": 2**31 - 1, "Boolean_input": True, "Enumeration_input": 2,
         "Float64_continuous_input": 0.1, "Float64_discrete_input": 1e-300}


def yaml_value(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else repr(v)


def scenario(fmu: Path, name: str, duration: float, step: float, loop: str, inputs: dict | None = None,
             parameters: dict | None = None):
    ins = ", ".join(f"A.{k}: {yaml_value(v)}" for k, v in (inputs or {}).items())
    pars = ", ".join(f"{k}: {yaml_value(v)}" for k, v in (parameters or {}).items())
    return one_fmu_plant(fmu, name, duration, step, loop, fmu_extra=f", parameters: {{{pars}}}",
                         plant_extra=f"inputs: {{{ins}}}")


def test_the_committed_fmus_are_the_ones_the_build_script_recorded():
    sums = dict(reversed(line.split()) for line in (DATA / "SHA256SUMS").read_text().splitlines())
    assert set(sums) == {"fmi2/Feedthrough.fmu", "fmi2/Stair.fmu", "fmi3/Feedthrough.fmu", "fmi3/Stair.fmu"}
    for rel, digest in sums.items():
        assert hashlib.sha256((DATA / rel).read_bytes()).hexdigest() == digest, rel
    prov = (DATA / "PROVENANCE").read_text()
    assert "commit: 1258711a41e28b1c25e058abd04f6214beefa3cb" in prov
    assert "BSD" in (DATA / "LICENSE.txt").read_text()


@pytest.mark.parametrize("fmu, edge", [(FEED3, EDGE3), (FEED2, EDGE2)], ids=["fmi3", "fmi2"])
@pytest.mark.parametrize("loop", LOOPS)
def test_feedthrough_gives_fmpys_values_exactly_in_each_type(tmp_path, fmu, edge, loop):
    outs = [k.replace("input", "output") for k in edge]
    ref = simulate_fmu(str(fmu), start_values=edge, stop_time=1.0, output_interval=STEP, output=outs)
    s = run_scenario(scenario(fmu, f"feed_{loop}", 1.0, STEP, loop, inputs=edge), tmp_path)
    assert s["status"] == "complete" and s["master_loop"] == loop
    with open_run(s["run_file"]) as f:
        np.testing.assert_array_equal(f["traces/time"][:], ref["time"])
        for name in outs:
            got = f[f"traces/A.{name}"][:]
            want = ref[name][1:]  # fmpy's row 0 is before the inputs are set: compare from the first step
            assert got[1:].tolist() == want.tolist(), name
            if ref.dtype[name].kind in "iub":
                assert got.dtype.kind == ref.dtype[name].kind and got.dtype.itemsize >= ref.dtype[name].itemsize
    assert int(ref["Int32_output"][-1]) == edge["Int32_input"]
    if "UInt64_input" in edge:
        assert int(ref["UInt64_output"][-1]) == 2**53 and int(ref["Int64_output"][-1]) == -2**53
        assert float(ref["Float32_continuous_output"][-1]) == float(np.float32(0.1))  # 0.10000000149...


@pytest.mark.parametrize("loop", LOOPS)
def test_stair_fmi2_cs_ends_complete_at_9_s_like_fmpy(tmp_path, loop):
    ref = simulate_fmu(str(STAIR2), stop_time=10.0, output_interval=0.2, output=["counter"])
    assert ref["time"][-1] == pytest.approx(9.0) and ref["counter"][-1] == 10
    s = run_scenario(scenario(STAIR2, f"stair_{loop}", 10.0, 0.2, loop), tmp_path)
    assert s["status"] == "complete" and s["error"] is None
    assert s["stop_reason"] == "fmu_terminated" and s["stopped_by"] == "A"
    assert s["stop_time_s"] == pytest.approx(9.0, abs=1e-9)
    with open_run(s["run_file"]) as f:
        np.testing.assert_allclose(f["traces/time"][:], ref["time"], rtol=0, atol=1e-12)
        assert f["traces/A.counter"][:].tolist() == ref["counter"].tolist()
        assert run_info(f)["status"] == "complete"
    # the counter's steps are at whole seconds: 1 until 1 s, 10 from 9 s
    assert ref["counter"].tolist() == [int(np.floor(t + 1e-9)) + 1 for t in ref["time"]]


@pytest.mark.parametrize("fmu", [FEED3, FEED2, STAIR2, DATA / "fmi3" / "Stair.fmu"], ids=lambda p: p.parent.name + p.stem)
def test_fmu_check_accepts_the_reference_fmus(fmu):
    problems, report = check_fmu(fmu)
    assert problems == []
    assert report.startswith(f"{fmu.stem} (FMI {fmu.parent.name[-1]}.0")
