"""Open-loop plant runs: the parked (uncontrolled) plant and the three-FMU wiring."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from icpwb.cosim.results.beats import per_beat
from icpwb.cosim.fmi.fmu import FMUInstance
from .plain import run_coupled

PHANTOM_BALLOON = [("Phantom", "icp", "Balloon", "icp"),
                   ("Balloon", "volume", "Phantom", "balloon_volume")]
# The three-FMU plant in Gauss-Seidel order Motor -> Balloon -> Phantom: the motor sees
# the load force of the previous step, the balloon the fresh position, the phantom the
# fresh balloon volume (its icp output depends on it instantly).
PLANT = [("Balloon", "load_force", "Motor", "load_force"),
         ("Motor", "position", "Balloon", "position")] + PHANTOM_BALLOON


@dataclass
class BeatStats:
    heart_rate: float
    mean_mmHg: float
    p2p_mmHg: float  # mean over beats of (max - min) within each beat
    beats: int


def beat_stats(time: np.ndarray, icp: np.ndarray, heart_rate: float, t_first: float,
               skip_s: float = 2.0) -> BeatStats:
    """Per-beat mean and peak-to-peak of ICP, beats delimited by the true R peaks."""
    period = 60.0 / heart_rate
    starts = np.arange(t_first, time[-1] - period + 1e-9, period)
    starts = starts[starts >= skip_s]
    table = per_beat(time, icp, np.append(starts, starts[-1] + period))
    return BeatStats(heart_rate, float(np.mean(table["mean"])), float(np.mean(table["p2p"])),
                     len(starts))


def parked_plant(fmu_dir: Path, heart_rate: float, duration: float = 12.0, step: float = 1e-3,
                 phantom: str = "Phantom", position_mm: float = 0.63,
                 balloon_position: callable = None) -> dict[str, np.ndarray]:
    """Balloon + phantom with the piston held at position_mm (or balloon_position(t))."""
    units = [FMUInstance(fmu_dir / "Balloon.fmu", "Balloon"),
             FMUInstance(fmu_dir / f"{phantom}.fmu", "Phantom")]
    pos = balloon_position or (lambda t: position_mm)
    try:
        return run_coupled(units, PHANTOM_BALLOON, duration, step,
                           record=[("Phantom", "icp"), ("Phantom", "ecg"), ("Balloon", "volume"),
                                   ("Balloon", "load_force")],
                           drive=lambda t, row: {("Balloon", "position"): pos(t)},
                           start_values={"Phantom": {"heart_rate": heart_rate}})
    finally:
        for u in units:
            u.close()


def triggered(shape, t_first: float, heart_rate: float):
    """Position reference with one pulse per true R peak (ideal trigger, no latency)."""
    period = 60.0 / heart_rate

    def position(t: float) -> float:
        since = (t - t_first) % period if t >= t_first else -1.0
        return shape.position(since)

    return position
