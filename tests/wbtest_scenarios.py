"""Scenario texts for the master, fault and batch tests."""
from __future__ import annotations

import textwrap
from pathlib import Path

from icpwb.cosim.config.scenario import Loaded, load_scenario_text

THREE_FMU = """
name: {name}
duration: {duration}
seed: {seed}
roles: {{icp: Phantom.icp, ecg: Phantom.ecg, position: Motor.position, velocity: Motor.velocity,
        current: Motor.current, balloon_volume: Balloon.volume}}
plant:
  communication_step: 0.001
  fmus:
    Motor: {{path: builtin:Motor}}
    Balloon: {{path: builtin:Balloon}}
    Phantom: {{path: builtin:Phantom, parameters: {{heart_rate: {hr}}}}}
  connections:
    - Balloon.load_force -> Motor.load_force
    - Motor.position -> Balloon.position
    - Phantom.icp -> Balloon.icp
    - Balloon.volume -> Phantom.balloon_volume
  noise: {{Motor.position: {noise}}}
controller:
  type: python
  class: wbtest_controllers:Hold
  options: {{target_mm: 1.2}}
output: {{dir: runs}}
"""

PARKED = """
name: {name}
duration: {duration}
seed: {seed}
roles: {{icp: Phantom.icp, ecg: Phantom.ecg, balloon_volume: Balloon.volume}}
plant:
  fmus:
    Balloon: {{path: builtin:Balloon}}
    Phantom: {{path: builtin:Phantom, parameters: {{heart_rate: {hr}}}}}
  connections:
    - Phantom.icp -> Balloon.icp
    - Balloon.volume -> Phantom.balloon_volume
  inputs: {{Balloon.position: 0.63}}
  noise: {{Phantom.icp: {noise}}}
controller:
  type: python
  class: wbtest_controllers:Echo
"""


def scenario(template: str, base_dir: Path, name: str = "t", duration: float = 2.0,
             seed: int = 1, hr: float = 60, noise: float = 0.0, extra: str = "") -> Loaded:
    text = template.format(name=name, duration=duration, seed=seed, hr=hr, noise=noise)
    return load_scenario_text(text + textwrap.dedent(extra), f"{name}.yaml", base_dir)


def write(template: str, path: Path, **kw) -> Path:
    kw = {"name": path.stem, "duration": 2.0, "seed": 1, "hr": 60, "noise": 0.0} | kw
    extra = kw.pop("extra", "")
    path.write_text(template.format(**kw) + textwrap.dedent(extra))
    return path


def one_fmu_plant(fmu: Path, name: str, duration: float, step: float, loop: str = "python",
                  fmu_extra: str = "", plant_extra: str = "") -> Loaded:
    """A plant of one FMU named A and no controller; `fmu_extra` goes inside A's mapping
    (", parameters: {...}"), `plant_extra` is one more line under `plant:`."""
    text = textwrap.dedent(f"""\
        name: {name}
        duration: {duration}
        plant:
          communication_step: {step}
          master: {loop}
          fmus:
            A: {{path: {fmu.name}{fmu_extra}}}
        """) + (f"  {plant_extra}\n" if plant_extra else "")
    return load_scenario_text(text, f"{name}.yaml", fmu.parent)


def si_plant(fmu: Path, name: str, extra: str = "", duration: float = 2.0, controller: str = "none",
             position: float = 0.63, seed: int = 1) -> Loaded:
    """The tests' SI phantom (tests/c_fmus.py SI_PHANTOM, `extra`: more of its FMU entry,
    e.g. ", interface: me") coupled to the built-in balloon at 1 ms, heart rate 1 Hz."""
    text = textwrap.dedent(f"""\
        name: {name}
        duration: {duration}
        seed: {seed}
        roles: {{icp: Brain.p_icp, ecg: Brain.ecg_V, balloon_volume: Balloon.volume}}
        plant:
          communication_step: 0.001
          fmus:
            Balloon: {{path: builtin:Balloon}}
            Brain: {{path: {fmu.name}{extra}}}
          connections: [Brain.p_icp -> Balloon.icp, Balloon.volume -> Brain.v_balloon]
          inputs: {{Balloon.position: {position}, Brain.heart_rate: 1.0}}
        controller: {{type: {controller}}}
        """)
    return load_scenario_text(text, f"{name}.yaml", fmu.parent)


def typed_me_pair(fmu: Path, duration: float) -> Loaded:
    """The typed-I/O FMU twice: A through Co-Simulation drives B's discrete inputs through
    Model Exchange (inputs that change only at events)."""
    text = textwrap.dedent(f"""\
        name: discrete_me
        duration: {duration}
        plant:
          communication_step: 0.001
          fmus:
            A: {{path: {fmu.name}}}
            B: {{path: {fmu.name}, interface: me}}
          connections: [A.n_out -> B.n_in, A.b_out -> B.b_in, A.count -> B.x_in]
          inputs: {{A.n_in: 3, A.b_in: true}}
        """)
    return load_scenario_text(text, "d.yaml", fmu.parent)
