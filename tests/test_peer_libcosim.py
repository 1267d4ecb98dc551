"""benchmarks/peer_libcosim.py without libcosimpy: its help, its one-line refusal, its case logic.

CI installs `.[test]`, which has no libcosimpy; the benchmark itself runs with `.[bench]`
(docs/figures.md, Speed)."""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "peer_libcosim.py"


def run(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=120, env=env)


def test_help_lists_the_options():
    proc = run("--help")
    assert proc.returncode == 0, proc.stderr
    for option in ("--duration", "--step", "--repeats", "--reference-src", "--only", "--json"):
        assert option in proc.stdout


def test_without_libcosimpy_one_line_names_the_package(tmp_path):
    # a module of the same name earlier on the path that fails to import, whether or
    # not the real package is installed
    (tmp_path / "libcosimpy.py").write_text("raise ImportError('not here')\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = run("--duration", "0.1", "--repeats", "1", env=env)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "libcosimpy" in lines[0] and "pip install" in lines[0]


def test_bad_step_is_refused_before_anything_runs():
    proc = run("--step", "1e-10")
    assert proc.returncode == 2
    assert "nanoseconds" in proc.stderr.strip().splitlines()[-1]


def load():
    spec = importlib.util.spec_from_file_location("peer_libcosim", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["peer_libcosim"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_same_scheme_only_when_every_source_steps_after_its_destination():
    mod = load()
    p = Path("x.fmu")

    def case(order, connections):
        return mod.Case("c", {n: p for n in order}, tuple(connections), {}, {}, ())

    chain = ["A.y -> B.u", "B.y -> C.u"]
    assert case("CBA", chain).jacobi  # each input sees the previous step's output
    assert not case("ABC", chain).jacobi  # B sees A's output of the same step
    assert not case("CAB", chain).jacobi
    assert case("A", []).jacobi
    feedback = ["A.y -> B.u", "B.y -> A.u"]
    assert not case("AB", feedback).jacobi and not case("BA", feedback).jacobi
    assert case("CBA", chain).links == [("A", "y", "B", "u"), ("B", "y", "C", "u")]


def test_jacobi_loop_is_the_masters_step_where_the_schemes_agree(fmu_dir, tmp_path):
    # The loop that stands in for libcosim's step on the coupled plants: on the
    # feed-forward chain (a Jacobi step in the master too) it must give the master's
    # traces; on plant_only's feedback loop (Gauss-Seidel in the master) it must not.
    import numpy as np

    from icpwb.cosim.config.scenario import parse_scenario

    mod = load()
    plant = {m: fmu_dir / f"{m}.fmu" for m in ("Motor", "Balloon", "Phantom")}
    by_name = {c.name.split(" (")[0]: c for c in mod.cases(mod.reference_fmus(None, tmp_path), plant)}
    h, n = 0.001, 500
    for name, same in (("Phantom -> Balloon -> Motor", True), ("Balloon <-> Phantom", False)):
        case = by_name[name]
        assert case.jacobi is same
        loaded = parse_scenario(mod.scenario(case, n * h, h), "peer", tmp_path)
        run, _ = mod.run_icpwb(loaded, tmp_path / "run.h5", n)
        loop = mod.jacobi_loop(case, h, n, tmp_path)
        assert np.allclose(run.time, np.arange(n + 1) * h, rtol=0, atol=1e-12)
        worst = max(float(np.max(np.abs(run.traces[c] - loop[c])) / np.max(np.abs(loop[c])))
                    for c in case.record)
        if same:
            assert worst <= mod.ROUND_OFF, (name, worst)
        else:
            assert worst > 1e-5, (name, worst)  # one step of coupling delay on the ICP
