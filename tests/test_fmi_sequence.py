"""The FMI calling sequence and an FMU's request to terminate, checked against fmpy.

- Start values and parameters are set after fmi2SetupExperiment, as fmpy and libcosim
  do: ResetIO (tests/third_party/reset_setup.c) resets every value in
  fmi2SetupExperiment, as 20-sim's FMUs do, so a parameter set before it is lost.
- Stair (tests/third_party/stair.c, the Reference FMU Stair's behaviour) asks to
  terminate when its counter reaches 10, at t = 9 s: FMI 2 CS with fmi2Discard and
  fmi2Terminated, FMI 3 CS with terminateSimulation, ME in the event update. The run
  ends there `complete`, with stop_reason fmu_terminated, and its trace is fmpy's.
"""
from __future__ import annotations

import json
import re
import textwrap

import numpy as np
import pytest

from icpwb.cosim.config.names import ScenarioError
from fmpy import simulate_fmu

import c_fmus
from wbtest_scenarios import one_fmu_plant
from icpwb.cosim.config.scenario import load_scenario_text
from icpwb.cosim.results.recorder import open_run, run_info
from icpwb.cosim.run.runner import RunFailed, run_scenario

LOOPS = ("python", "compiled")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    work = tmp_path_factory.mktemp("fmiseq")
    out = {("stair", fmi, i): c_fmus.build(c_fmus.STAIR, work, fmi, (i,)) for fmi in (2, 3) for i in ("cs", "me")}
    out["reset"] = c_fmus.build(c_fmus.RESET_IO, work, 2, ("cs",))
    out["typed2"] = c_fmus.build(c_fmus.TYPED_IO, work, 2, ("cs",))
    return out


def scenario(fmu, name: str, duration: float, step: float, extra: str = "", loop: str = "python"):
    return one_fmu_plant(fmu, name, duration, step, loop, fmu_extra=extra)


def traces(run_file, names):
    with open_run(run_file) as f:
        return f["traces/time"][:], {n: f[f"traces/A.{n}"][:] for n in names}


@pytest.mark.parametrize("loop", LOOPS)
def test_parameters_set_after_setup_experiment_reach_the_run(fmus, tmp_path, loop):
    fmu = fmus["reset"]
    params = {"gain": 3.0, "offset": 5}
    ref = simulate_fmu(str(fmu), stop_time=0.05, output_interval=0.01, start_values=params,
                       output=["x_out", "n_out"])
    s = run_scenario(scenario(fmu, "reset", 0.05, 0.01, ", parameters: {gain: 3.0, offset: 5}", loop),
                     tmp_path)
    assert s["status"] == "complete"
    t, got = traces(s["run_file"], ["x_out", "n_out"])
    np.testing.assert_array_equal(t, ref["time"])
    np.testing.assert_array_equal(got["x_out"], ref["x_out"])
    np.testing.assert_array_equal(got["n_out"], ref["n_out"])
    assert got["n_out"][-1] == 5 + 5  # n_in 0 + 5 steps + offset 5: the offset survived setup
    assert got["x_out"][-1] == 3.0 * 0.5 * 5  # gain 3, not the default 1


@pytest.mark.parametrize("fmi, interface", [(2, "cs"), (3, "cs"), (2, "me"), (3, "me")])
@pytest.mark.parametrize("loop", LOOPS)
def test_stair_terminating_ends_the_run_complete_with_fmpys_values(fmus, tmp_path, fmi, interface, loop):
    fmu = fmus[("stair", fmi, interface)]
    ref = simulate_fmu(str(fmu), stop_time=10.0, output_interval=0.2, output=["counter"], record_events=False)
    if interface == "cs":
        assert ref["time"][-1] == 9.0 and ref["counter"][-1] == 10  # fmpy stops at 9 s
    else:  # fmpy's ME loop leaves at the terminating event before its row: add the CS row
        assert ref["time"][-1] == pytest.approx(8.8) and ref["counter"][-1] == 9
        cs = simulate_fmu(str(fmus[("stair", fmi, "cs")]), stop_time=10.0, output_interval=0.2,
                          output=["counter"])
        ref = np.concatenate([ref, cs[-1:]])
    extra = ", interface: me" if interface == "me" else ""
    s = run_scenario(scenario(fmu, f"stair{fmi}{interface}", 10.0, 0.2, extra, loop), tmp_path)
    assert s["status"] == "complete" and s["error"] is None
    assert s["stop_reason"] == "fmu_terminated" and s["stopped_by"] == "A"
    assert s["stop_time_s"] == pytest.approx(9.0, abs=1e-12)
    assert "terminate" in s["stop_message"]
    t, got = traces(s["run_file"], ["counter"])
    np.testing.assert_array_equal(t, ref["time"])
    np.testing.assert_array_equal(got["counter"], ref["counter"])
    with open_run(s["run_file"]) as f:
        end = run_info(f)
    assert end["status"] == "complete"
    assert end["stop_reason"] == "fmu_terminated" and end["stop_time_s"] == pytest.approx(9.0, abs=1e-12)
    on_disk = json.loads((tmp_path / f"stair{fmi}{interface}" / "summary.json").read_text())
    assert on_disk["stop_reason"] == "fmu_terminated"


def test_a_run_to_its_duration_says_so(fmus, tmp_path):
    s = run_scenario(scenario(fmus[("stair", 2, "cs")], "short", 2.0, 0.2), tmp_path)
    assert s["status"] == "complete"
    assert s["stop_reason"] == "duration" and s["stop_time_s"] == pytest.approx(2.0)
    assert "stopped_by" not in s


@pytest.mark.parametrize("loop", LOOPS)
def test_an_fmi2_fmu_terminating_mid_plant_ends_every_fmu_at_that_step(fmus, tmp_path, loop):
    """TypedIO (FMI 2) asks to terminate after 7 steps; the FMU after it in stepping
    order still takes that step, so the last row is one instant."""
    fmu = fmus["typed2"]
    text = textwrap.dedent(f"""\
        name: two
        duration: 0.02
        plant:
          master: {loop}
          fmus:
            A: {{path: {fmu.name}, parameters: {{stop_after: 7}}}}
            B: {{path: {fmu.name}}}
          connections: [A.n_out -> B.n_in]
        """)
    s = run_scenario(load_scenario_text(text, "two.yaml", fmu.parent), tmp_path)
    assert s["status"] == "complete" and s["stop_reason"] == "fmu_terminated" and s["stopped_by"] == "A"
    assert s["stop_time_s"] == pytest.approx(0.007)
    with open_run(s["run_file"]) as f:
        assert f["traces/time"][-1] == pytest.approx(0.007)
        assert f["traces/A.count"][-1] == 7
        assert f["traces/B.count"][-1] == 7  # B took the 7th step too
        # B, stepped after A (Gauss-Seidel), got A's output read after A's terminating step
        assert f["traces/A.n_out"][-1] == 7 and f["traces/B.n_out"][-1] == 7 + 7


# ------------------------------------------------------------------ typed signal tables
def typed_signals(fmu, inputs: str, loop: str = "python"):
    text = textwrap.dedent(f"""\
        name: typed
        duration: 0.01
        plant:
          master: {loop}
          fmus:
            A: {{path: {fmu.name}}}
          inputs: {inputs}
        """)
    return load_scenario_text(text, "typed.yaml", fmu.parent)


@pytest.mark.parametrize("loop", LOOPS)
def test_signal_tables_drive_integer_boolean_and_enumeration_inputs(fmus, tmp_path, loop):
    """TypedIO (FMI 2): n_out = n_in + count, b_out = b_in xor (count odd), mode_out = mode_in,
    with count the steps taken; the input set before step k is the signal at k h."""
    fmu = fmus["typed2"]
    inputs = ("{A.n_in: {steps: [[0, -3], [0.004, 40]]}, "
              "A.b_in: {table: {time: [0, 0.005], value: [0, 1], interpolation: hold}}, "
              "A.mode_in: {steps: [[0, 1], [0.006, 3]]}}")
    s = run_scenario(typed_signals(fmu, inputs, loop), tmp_path)
    assert s["status"] == "complete", s["error"]
    with open_run(s["run_file"]) as f:
        t = f["traces/time"][:]
        n, b, mode = f["traces/A.n_out"][:], f["traces/A.b_out"][:], f["traces/A.mode_out"][:]
    count = np.arange(len(t))
    k_in = np.maximum(count - 1, 0) * 1e-3  # the time of the input that the step from there used
    n_in = np.where(k_in >= 0.004 - 1e-12, 40, -3)
    b_in = k_in >= 0.005 - 1e-12
    mode_in = np.where(k_in >= 0.006 - 1e-12, 3, 1)
    np.testing.assert_array_equal(n[1:], (n_in + count)[1:])
    np.testing.assert_array_equal(b[1:].astype(bool), (b_in ^ (count % 2 == 1))[1:])
    np.testing.assert_array_equal(mode[1:], mode_in[1:])


@pytest.mark.parametrize("inputs, message", [
    ("{A.b_in: {table: {time: [0, 0.01], value: [0, 1]}}}",
     r"^plant\.inputs\.A\.b_in: the signal is 0\.1 at t=0\.001 s, but b_in is Boolean: Boolean variable "
     r"needs true or false \(a signal drives a Boolean with 0 and 1\)$"),
    ("{A.n_in: {ramp: {from: 0, to: 1, duration_s: 0.01}}}",
     r"^plant\.inputs\.A\.n_in: the signal is 0\.1 at t=0\.001 s, but n_in is Integer: Integer variable "
     r"needs a whole number \(a table with interpolation: hold keeps its values\)$"),
    ("{A.n_in: {steps: [[0, 3.0e9]]}}",
     r"^plant\.inputs\.A\.n_in: the signal is 3000000000\.0 at t=0 s, but n_in is Integer: out of the "
     r"Integer range"),
    ("{A.mode_in: {steps: [[0, 1], [0.002, 7]]}}",
     r"^plant\.inputs\.A\.mode_in: the signal is 7\.0 at t=0\.002 s, but mode_in is Enumeration: 7 is not "
     r"a value of Mode \(Off=1, Slow=2, Fast=3\)$"),
])
def test_a_signal_value_a_typed_input_cannot_take_is_refused_in_one_line(fmus, tmp_path, inputs, message):
    with pytest.raises(RunFailed) as info:
        run_scenario(typed_signals(fmus["typed2"], inputs), tmp_path)
    error = info.value.summary["error"]
    assert "\n" not in error
    assert re.search(message, error), error


# ------------------------------------------------------------------ one validator
_DESCRIPTION_EDITS = {
    "fmi39": (3, lambda x: x.replace('fmiVersion="3.0"', 'fmiVersion="3.9"'),
              "FMI 3.9 FMU; the master runs FMI 2.0 and 3.0 FMUs"),
    "badindex": (2, lambda x: x.replace('<Outputs><Unknown index="1"/>', '<Outputs><Unknown index="9"/>'),
                 "invalid modelDescription.xml (ModelStructure: an Unknown (index 9) refers to variable 9, "
                 "but ModelVariables has 2)"),
    "baddeps": (2, lambda x: x.replace('<Outputs><Unknown index="1"/>',
                                       '<Outputs><Unknown index="1" dependencies="2 5"/>'),
                "invalid modelDescription.xml (ModelStructure: an Unknown (index 1) refers to variable 5, "
                "but ModelVariables has 2)"),
    "badvr": (3, lambda x: x.replace('<Output valueReference="0"/>', '<Output valueReference="77"/>'),
              "invalid modelDescription.xml (ModelStructure: Output (valueReference 77) refers to value "
              "reference 77, which no variable has)"),
    "untyped": (2, lambda x: x.replace('<Integer start="1"/></ScalarVariable>', '</ScalarVariable>', 1),
                "invalid modelDescription.xml (variable 1 'counter' has no type element (Real, Integer, "
                "Boolean, String or Enumeration))"),
}


@pytest.mark.parametrize("case", sorted(_DESCRIPTION_EDITS))
def test_fmu_check_and_run_refuse_a_bad_description_with_the_same_line(tmp_path, case):
    from icpwb.cosim.fmi.check import check_fmu
    from icpwb.cosim.fmi.fmu import FMUError
    from icpwb.cosim.fmi.load import load_fmu

    fmi, edit, why = _DESCRIPTION_EDITS[case]
    fmu = c_fmus.build(c_fmus.STAIR, tmp_path, fmi, ("cs",), name=case, xml_edit=edit)
    assert check_fmu(fmu) == ([why], "")
    with pytest.raises(FMUError) as info:
        load_fmu(fmu)
    assert str(info.value) == f"{fmu}: {why}"
    with pytest.raises(ScenarioError, match=re.escape(why) + "$"):  # refused before any folder
        run_scenario(scenario(fmu, case, 1.0, 0.2), tmp_path / "runs")
    assert not (tmp_path / "runs").exists()


def test_fmu_check_accepts_what_run_accepts(fmus):
    from icpwb.cosim.fmi.check import check_fmu

    for key in (("stair", 2, "cs"), ("stair", 3, "me"), "reset"):
        problems, report = check_fmu(fmus[key])
        assert problems == [] and "runs (the default)" in report
