"""The package's shape: one namespace, rooms that import only downwards, no import circles.

Every import statement counts, function-local ones included (a circle that only closes
at call time is still a circle)."""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"icpwb": "icpwb", "icpwb.cosim": "cosim", "icpwb.control": "control",
           "icpwb.learning": "learning", "icpwb.models_fmu": "models_fmu"}
# Rank of each room of the framework; a module may import its own room and lower ones.
ROOMS = {"errors": 0, "values": 0, "plugins": 0, "fmi": 1, "config": 2, "results": 3,
         "step": 4, "run": 5, "link": 5, "cli": 6}
OLD_TOP = {"cosim", "control", "learning", "models_fmu"}


def modules() -> dict[str, Path]:
    found = {}
    for pkg, folder in FOLDERS.items():
        for f in (ROOT / folder).rglob("*.py"):
            rel = f.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            found[".".join([pkg, *parts])] = f
    return found


def imports_of(name: str, path: Path) -> set[str]:
    """Every module `name` imports (absolute names), wherever the statement stands."""
    is_pkg = path.name == "__init__.py"
    base = name if is_pkg else name.rpartition(".")[0]
    out = set()
    tree = ast.parse(path.read_text(), str(path))
    typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If)
                   and ast.unparse(block.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING")
                   for stmt in block.body for n in ast.walk(stmt)}
    for node in ast.walk(tree):
        if id(node) in typing_only:  # annotations only: never executed
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base.split(".")[: len(base.split(".")) - node.level + 1]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in node.names}  # `from pkg import module`
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    mods = modules()
    return {m: {i for i in imports_of(m, p) if i in mods and i != m} for m, p in mods.items()}


def test_every_package_folder_is_mapped_in_pyproject():
    text = (ROOT / "pyproject.toml").read_text()
    pkgs = {m for m, p in modules().items() if p.name == "__init__.py"}
    for pkg in pkgs:
        assert f'"{pkg}"' in text, f"{pkg} is not listed in pyproject's packages"


def test_no_import_circles(graph):
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert circles == []


def _room(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[2] if len(parts) > 2 and parts[1] == "cosim" else None


def test_rooms_import_only_downwards(graph):
    wrong = []
    for mod, deps in graph.items():
        room = _room(mod)
        if room is None:
            continue
        for dep in deps:
            if dep.startswith(("icpwb.control", "icpwb.learning")):
                wrong.append(f"{mod} imports the plug-in {dep}")
            elif _room(dep) is not None and ROOMS[_room(dep)] > ROOMS[room]:
                wrong.append(f"{mod} ({room}) imports {dep} ({_room(dep)})")
    assert wrong == []


def test_toolchain_and_controllers_stay_below(graph):
    wrong = [f"{m} imports {d}" for m, deps in graph.items() for d in deps
             if (m.startswith("icpwb.models_fmu")
                 and not d.startswith(("icpwb.models_fmu", "icpwb.errors")))
             or (m.startswith("icpwb.control") and d.startswith("icpwb.learning"))]
    assert wrong == []


def test_no_module_uses_the_old_top_level_names():
    wrong = []
    for mod, path in modules().items():
        for imp in imports_of(mod, path):
            if imp.split(".")[0] in OLD_TOP:
                wrong.append(f"{mod}: {imp}")
    assert wrong == []


def test_python_control_and_the_workbench_coexist(tmp_path):
    """python-control's `control` package is untouched by the workbench's control/ folder."""
    code = ("import control, icpwb.control.tracking as t\n"
            "assert control.tf(1, [1, 1]).den[0][0].tolist() == [1.0, 1.0]\n"
            "assert 'site-packages' in control.__file__, control.__file__\n"
            "print(t.__name__)")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "icpwb.control.tracking"


def test_the_wheel_installs_one_top_level_package_beside_python_control(tmp_path):
    """A regular (non-editable) install: every file under icpwb/, python-control intact."""
    import zipfile

    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w",
                            str(tmp_path / "dist"), str(ROOT)], capture_output=True, text=True,
                           timeout=600, env=env)
    assert built.returncode == 0, built.stderr[-2000:]
    wheel = next((tmp_path / "dist").glob("icp_workbench-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"icpwb", wheel.name.split("-py3")[0] + ".dist-info"}
    assert "icpwb/cosim/step/c/kernel.c" in names and "icpwb/models_fmu/modelica/Phantom.mo" in names
    shipped = {f"icpwb/scenarios/{p.relative_to(ROOT / 'scenarios').as_posix()}"
               for p in (ROOT / "scenarios").rglob("*") if p.suffix in (".yaml", ".json", ".csv")}
    assert shipped and shipped <= set(names), sorted(shipped - set(names))
    site = tmp_path / "site"
    inst = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                           str(site), str(wheel)], capture_output=True, text=True, timeout=600, env=env)
    assert inst.returncode == 0, inst.stderr[-2000:]
    code = ("import control, icpwb.control.tracking, icpwb.cosim.cli\n"
            "from icpwb.cosim.config.scenario import DEFAULT_SCENARIO, load_scenario\n"
            "assert control.tf(1, [1, 2]).den[0][0].tolist() == [1.0, 2.0]\n"
            "print(icpwb.control.tracking.__file__)\n"
            "print(load_scenario(DEFAULT_SCENARIO).output_root())")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120, env=dict(env, PYTHONPATH=str(site)))
    assert out.returncode == 0, out.stderr
    module_file, output_root = out.stdout.split()
    assert module_file.startswith(str(site / "icpwb" / "control"))
    # the built-in scenarios come with the wheel; their runs go to ./runs, not into site-packages
    assert output_root == str((tmp_path / "runs").resolve())
