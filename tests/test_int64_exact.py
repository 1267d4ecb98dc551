"""64-bit integers carried exactly end to end, checked against fmpy and hand-computed values.

The Reference FMU Feedthrough (FMI 3, tests/data/reference_fmus) copies each input to
its output, so every recorded Int64/UInt64 output must equal the value the scenario set,
and fmpy's `simulate_fmu` must give the same integer: at the types' extremes and at
2**53 + 1, the first integer a float64 cannot hold. The values travel on the exact side
path (icpwb.cosim.fmi.types: xbus) as constants, parameters, connections between two
FMUs and records (int64 / uint64 datasets); where one must be read as a float64 (a
controller measurement, a Real input, a connection with a transformation, a limit, a
signal table) a value beyond 2**53 is refused in one line naming the variable, what
reads it and the time.
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

from icpwb.cosim.config.names import ScenarioError
from icpwb.cosim.config.scenario import load_scenario_text
from icpwb.cosim.results.recorder import open_run, run_info
from icpwb.cosim.run.runner import RunFailed, run_scenario
from wbtest_scenarios import one_fmu_plant

FEED3 = Path(__file__).parent / "data" / "reference_fmus" / "fmi3" / "Feedthrough.fmu"
STEP = 0.1  # Feedthrough's fixedInternalStepSize
LOOPS = ("python", "compiled")
BEYOND = 2**53 + 1  # the first integer a float64 cannot hold (float(BEYOND) == 2**53)

# (Int64, UInt64) pairs: the extremes of both types, 2**53 + 1 either way, and a UInt64
# beyond the Int64 range.
PAIRS = [(-2**63, 2**64 - 1), (2**63 - 1, BEYOND), (-BEYOND, 2**63)]


def _plant(name: str, loop: str, how: str, values: dict, interface: str = "cs", duration: float = 0.3):
    pairs = ", ".join(f"{'A.' if how == 'inputs' else ''}{k}: {v}" for k, v in values.items())
    fmu_extra = f", interface: {interface}" + (f", parameters: {{{pairs}}}" if how == "parameters" else "")
    return one_fmu_plant(FEED3, name, duration, STEP, loop, fmu_extra=fmu_extra,
                         plant_extra=f"inputs: {{{pairs}}}" if how == "inputs" else "")


def _ints(ds) -> list[int]:
    return [int(x) for x in ds[:]]


@pytest.mark.parametrize("int64, uint64", PAIRS)
@pytest.mark.parametrize("how", ["inputs", "parameters"])
@pytest.mark.parametrize("loop, interface", [("python", "cs"), ("compiled", "cs"), ("python", "me")])
def test_feedthrough_gives_fmpys_64_bit_values_exactly(tmp_path, int64, uint64, how, loop, interface):
    values = {"Int64_input": int64, "UInt64_input": uint64}
    ref = simulate_fmu(str(FEED3), start_values=values, stop_time=0.3, output_interval=STEP,
                       output=["Int64_output", "UInt64_output"])
    assert _ints(ref["Int64_output"])[1:] == [int64] * 3 and _ints(ref["UInt64_output"])[1:] == [uint64] * 3
    s = run_scenario(_plant(f"feed_{how}_{loop}_{interface}", loop, how, values, interface), tmp_path)
    assert s["status"] == "complete" and s["master_loop"] == loop
    with open_run(s["run_file"]) as f:
        for name, dtype, value in (("Int64_output", np.int64, int64), ("UInt64_output", np.uint64, uint64)):
            ds = f[f"traces/A.{name}"]
            assert ds.dtype == dtype and ds.attrs["fmi_type"] == name.split("_")[0]
            got = _ints(ds)
            assert got == [value] * 4, name  # the value itself at every row, t = 0 included
            assert got[1:] == _ints(ref[name])[1:], name  # fmpy's row 0 is before its inputs are set


def _chain(name: str, loop: str, connections: list[str], parameters: dict, extra: str = "",
           duration: float = 0.3, fmus: str = "ABC"):
    """Feedthrough instances `fmus` (A with `parameters`) and `connections`; `extra`:
    more lines under plant (two spaces in) and after it."""
    pars = ", ".join(f"{k}: {v}" for k, v in parameters.items())
    lines = [f"name: {name}", f"duration: {duration}", "plant:", f"  communication_step: {STEP}",
             f"  master: {loop}", "  fmus:"]
    lines += [f"    {u}: {{path: {FEED3.name}" + (f", parameters: {{{pars}}}}}" if u == "A" else "}")
              for u in fmus]
    lines.append(f"  connections: [{', '.join(connections)}]")
    return load_scenario_text("\n".join(lines) + "\n" + extra, f"{name}.yaml", FEED3.parent)


@pytest.mark.parametrize("loop", LOOPS)
def test_a_connection_between_two_fmus_carries_64_bit_values_exactly(tmp_path, loop):
    # A -> B: Int64 -> Int64, UInt64 -> UInt64 at the extremes; A -> C: Int32 -> Int64 and
    # UInt32 -> UInt64 (narrower to wider) at theirs.
    a = {"Int64_input": 2**63 - 1, "UInt64_input": 2**64 - 1, "Int32_input": -2**31, "UInt32_input": 2**32 - 1}
    conns = ["A.Int64_output -> B.Int64_input", "A.UInt64_output -> B.UInt64_input",
             "A.Int32_output -> C.Int64_input", "A.UInt32_output -> C.UInt64_input"]
    s = run_scenario(_chain(f"chain_{loop}", loop, conns, a), tmp_path)
    assert s["status"] == "complete" and s["master_loop"] == loop
    want = {"A.Int64_output": 2**63 - 1, "B.Int64_output": 2**63 - 1, "A.UInt64_output": 2**64 - 1,
            "B.UInt64_output": 2**64 - 1, "C.Int64_output": -2**31, "C.UInt64_output": 2**32 - 1}
    with open_run(s["run_file"]) as f:
        for ch, value in want.items():
            assert _ints(f[f"traces/{ch}"]) == [value] * 4, ch
        assert f["traces/C.Int64_output"].dtype == np.int64 and f["traces/B.UInt64_output"].dtype == np.uint64


@pytest.mark.parametrize("loop", LOOPS)
def test_a_64_bit_value_that_changes_is_carried_exactly_at_each_step(tmp_path, loop):
    # Held steps (whole numbers up to 2**53 in the float signal) into A; A's output feeds B
    # through its exact cell, copied again at each step. The row at (k + 1) h is after the
    # step from k h, which takes the sample at k h.
    extra = f"  inputs: {{A.UInt64_input: {{steps: [[0, 0], [0.1, {2**53 - 1}], [0.2, {2**53}]]}}}}\n"
    s = run_scenario(_chain(f"steps_{loop}", loop, ["A.UInt64_output -> B.UInt64_input"], {}, extra,
                            fmus="AB"), tmp_path)
    with open_run(s["run_file"]) as f:
        assert _ints(f["traces/B.UInt64_output"]) == [0, 0, 2**53 - 1, 2**53]


USES = {  # what reads A.Int64_output as a float64 -> (scenario part, the words naming it)
    "measurement": ("", "  period: 0.1\n  type: python\n  class: wbtest_controllers:Seen\n"
                        "  options: {measurement: A.Int64_output}\n",
                    "the controller measurement A.Int64_output"),
    "real_input": ("A.Int64_output -> B.Float64_continuous_input", "",
                   "the connection A.Int64_output -> B.Float64_continuous_input (Float64 input)"),
    "transformed": ("{from: A.Int64_output, to: B.Int64_input, offset: 1.0}", "",
                    "the connection A.Int64_output -> B.Int64_input (x 1 + 1)"),
    "limit": ("", "", "plant.limits.big"),
}


def _uses_scenario(name: str, loop: str, use: str, value_from_steps: bool):
    conn, ctrl, _ = USES[use]
    inputs = (f"  inputs: {{A.Int64_input: {{steps: [[0, 0], [0.2, {2**53}]]}}}}\n" if value_from_steps else "")
    limits = "  limits: {big: {channel: A.Int64_output, max: 1.0e300}}\n" if use == "limit" else ""
    extra = inputs + limits + (f"controller:\n{ctrl}" if ctrl else "")
    # A.Int64_input from a parameter (2**53 + 1 at once) or from held steps (2**53 from 0.2 s;
    # the Feedthrough adds nothing, so those stay exact: B adds the 1 through the transformation)
    pars = {} if value_from_steps else {"Int64_input": BEYOND}
    return _chain(name, loop, [conn] if conn else [], pars, extra, duration=0.5, fmus="AB")


@pytest.mark.parametrize("use", list(USES))
@pytest.mark.parametrize("loop", LOOPS)
def test_a_64_bit_value_beyond_2_53_read_as_a_float_is_refused_in_one_line(tmp_path, use, loop):
    with pytest.raises(RunFailed) as info:
        run_scenario(_uses_scenario(f"use_{use}_{loop}", loop, use, False), tmp_path)
    msg = str(info.value)
    assert "\n" not in msg
    assert (f"A: Int64_output = {BEYOND} is beyond 2**53: {USES[use][2]} reads it as a float64, "
            f"which cannot hold it exactly (while initialising, at t=0 s)") in msg
    with open_run(tmp_path / f"use_{use}_{loop}" / "run.h5") as f:
        assert run_info(f)["status"] == "failed"
        assert 2**53 not in _ints(f["traces/A.Int64_output"])  # nothing rounded was kept


@pytest.fixture(scope="module")
def typed3(tmp_path_factory) -> Path:
    from c_fmus import TYPED_IO, build

    return build(TYPED_IO, tmp_path_factory.mktemp("typed3"), 3, ("cs",))


@pytest.mark.parametrize("loop", LOOPS)
def test_the_refusal_names_the_step_where_the_value_first_needs_a_float(typed3, tmp_path, loop):
    # TypedIO's int64_out = int64_in + 1: held steps put 2**53 (a float64 holds it) into
    # int64_in from t = 0.003 s, so the measured int64_out is 2**53 + 1 after that step.
    text = textwrap.dedent(f"""\
        name: late_{loop}
        duration: 0.006
        plant:
          communication_step: 0.001
          master: {loop}
          fmus:
            A: {{path: {typed3.name}}}
          inputs: {{A.int64_in: {{steps: [[0, 0], [0.003, {2**53}]]}}}}
        controller: {{period: 0.001, type: python, class: wbtest_controllers:Seen,
                      options: {{measurement: A.int64_out}}}}
        """)
    with pytest.raises(RunFailed) as info:
        run_scenario(load_scenario_text(text, "late.yaml", typed3.parent), tmp_path)
    msg = str(info.value)
    assert "\n" not in msg
    assert (f"A: int64_out = {BEYOND} is beyond 2**53: the controller measurement A.int64_out reads it "
            f"as a float64, which cannot hold it exactly (in the communication step from t=0.003 s)") in msg
    with open_run(tmp_path / f"late_{loop}" / "run.h5") as f:
        assert run_info(f)["status"] == "failed"
        assert [float(x) for x in f["controller/seen"][:]] == [1.0, 1.0, 1.0, 1.0]  # t = 0 .. 0.003 s


def test_a_signal_value_a_float64_cannot_hold_is_refused_in_one_line(tmp_path):
    table = tmp_path / "big.csv"
    table.write_text(f"time,value\n0,0\n0.1,{BEYOND}\n")
    for spec, words in ((f"{{steps: [[0, {BEYOND}]]}}", f"{BEYOND} is beyond 2**53: a float64 cannot hold it exactly"),
                        ("{table: {csv: big.csv, interpolation: hold}}",
                         f"big.csv:3: {BEYOND} is beyond 2**53: a float64 cannot hold it exactly")):
        (tmp_path / FEED3.name).write_bytes(FEED3.read_bytes())
        text = textwrap.dedent(f"""\
            name: sig
            duration: 0.2
            plant:
              communication_step: {STEP}
              fmus:
                A: {{path: {FEED3.name}}}
              inputs: {{A.Int64_input: {spec}}}
            """)
        with pytest.raises((ScenarioError, RunFailed)) as info:
            run_scenario(load_scenario_text(text, "sig.yaml", tmp_path), tmp_path / "out")
        assert "\n" not in str(info.value) and words in str(info.value), str(info.value)


@pytest.mark.parametrize("loop", LOOPS)
@pytest.mark.parametrize("how, name, value", [("parameters", "uint64", 2**64 - 2), ("parameters", "int64", 2**53),
                                              ("inputs", "int64", BEYOND), ("inputs", "uint64", 2**64 - 1)])
def test_an_fmu_computing_on_64_bit_values_gets_them_exactly(typed3, tmp_path, loop, how, name, value):
    import fmpy

    # TypedIO's <int>_out = <int>_in + 1, wrapping as C's uint64 does: 2**64 - 1 + 1 is 0
    want = (value + 1) % 2**64 if name == "uint64" else value + 1
    setting = f"{'A.' if how == 'inputs' else ''}{name}_in: {value}"
    text = textwrap.dedent(f"""\
        name: typed_{loop}
        duration: 0.003
        plant:
          master: {loop}
          fmus:
            A: {{path: {typed3.name}{', parameters: {' + setting + '}' if how == 'parameters' else ''}}}
          inputs: {{{setting if how == 'inputs' else ''}}}
        """)
    s = run_scenario(load_scenario_text(text, "t.yaml", typed3.parent), tmp_path)
    assert s["status"] == "complete" and s["master_loop"] == loop
    ref = fmpy.simulate_fmu(str(typed3), start_values={f"{name}_in": value}, stop_time=0.003, step_size=0.001,
                            output=[f"{name}_out"])
    assert int(ref[f"{name}_out"][-1]) == want
    with open_run(s["run_file"]) as f:
        ds = f[f"traces/A.{name}_out"]
        assert ds.dtype == np.dtype(name)
        assert _ints(ds) == [want] * 4


@pytest.mark.parametrize("loop", LOOPS)
def test_a_rounded_real_into_a_64_bit_input_is_checked_against_the_types_range(tmp_path, loop):
    # float(2**63 - 1) is 2**63, which no Int64 holds: refused after rounding, never cast
    conn = ["{from: A.Float64_continuous_output, to: B.Int64_input, round: nearest}"]
    extra = "  inputs: {A.Float64_continuous_input: %s}\n"
    with pytest.raises(RunFailed) as info:
        run_scenario(_chain(f"r63_{loop}", loop, conn, {}, extra % "9.223372036854775808e+18", fmus="AB"),
                     tmp_path)
    assert "\n" not in str(info.value)
    assert "input B.Int64_input = 9.223372036854776e+18 after rounding is outside its range" in str(info.value)
    s = run_scenario(_chain(f"r62_{loop}", loop, conn, {}, extra % "4.611686018427387904e+18", fmus="AB"), tmp_path)
    with open_run(s["run_file"]) as f:
        assert _ints(f["traces/B.Int64_output"]) == [2**62] * 4
