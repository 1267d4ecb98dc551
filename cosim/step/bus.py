"""The bus layout: where every exchanged value lives, computed from names alone.

All values exchanged between FMUs, constant inputs and the controller live in one
float64 array. Its slots are, in order: the outputs each FMU must deliver (in stepping
order), the constant inputs, the controller's actuators. Each FMU's outputs are read
straight into its slice; its inputs are gathered from bus indices. Within one FMU,
outputs and inputs are grouped by the FMI call that carries them (`keys`: Real first,
then Integer, Boolean, ... in order of appearance), so that each call reads or writes a
contiguous slice. Integer, Boolean and Enumeration values travel as float64, exact up
to 2**53; Int64, UInt64 and FMI 3 Enumeration values are also held exactly in the
master's xbus, one raw 8-byte cell per slot of this layout (same index), which 64-bit
ports read and write (icpwb.cosim.fmi.types). This module is pure (no FMUs), so the
layout can be tested on its own; `icpwb.cosim.step.interface` checks the names against
the FMUs first.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icpwb.cosim.config.names import split_channel

CONSTANT, CONTROLLER = "plant.inputs", "controller"


@dataclass(frozen=True)
class UnitSlots:
    name: str
    outputs: list[str]  # variables read after each step, into bus[offset:offset+len]
    offset: int
    inputs: list[str]  # variables set before each step
    in_index: np.ndarray  # bus index of each input's source


@dataclass(frozen=True)
class BusLayout:
    slots: list[str]  # channel of each bus slot
    index: dict[str, int]
    units: list[UnitSlots]
    n_outputs: int  # slots [0, n_outputs) are FMU outputs

    def indices(self, channels: list[str]) -> np.ndarray:
        return np.array([self.index[c] for c in channels], dtype=np.intp)


def _grouped(names: list[str], unit: str, keys: dict[str, str] | None) -> list[str]:
    """`names` (variables of `unit`) grouped by their call key, Real first; stable."""
    if not keys:
        return names
    order: dict[str, int] = {"Real": 0}
    for n in names:
        order.setdefault(keys.get(f"{unit}.{n}", "Real"), len(order))
    return sorted(names, key=lambda n: order[keys.get(f"{unit}.{n}", "Real")])


def layout(units: list[str], driven: dict[str, str], constants: list[str], actuators: list[str],
           needed: list[str], keys: dict[str, str] | None = None) -> BusLayout:
    """The bus of FMUs `units` (stepping order).

    driven: input channel -> its source (an output channel, CONSTANT or CONTROLLER), in the
    order the inputs are set; needed: every channel that must be on the bus (connection
    sources, records, measurements, limits); actuators and constants are always there.
    keys: channel -> the FMI call group carrying it (default: all Real).
    """
    outs: dict[str, list[str]] = {u: [] for u in units}
    for ch in needed:
        f, v = split_channel(ch)
        if ch not in actuators and v not in outs[f]:
            outs[f].append(v)
    outs = {u: _grouped(vs, u, keys) for u, vs in outs.items()}
    slots = [f"{u}.{v}" for u in units for v in outs[u]]
    n_out = len(slots)
    slots += list(constants) + list(actuators)
    index = {ch: i for i, ch in enumerate(slots)}
    unit_slots, offset = [], 0
    for u in units:
        ins = _grouped([split_channel(ch)[1] for ch in driven if split_channel(ch)[0] == u], u, keys)
        src = [index[f"{u}.{v}"] if driven[f"{u}.{v}"] in (CONSTANT, CONTROLLER)
               else index[driven[f"{u}.{v}"]] for v in ins]
        unit_slots.append(UnitSlots(u, outs[u], offset, ins, np.array(src, dtype=np.intp)))
        offset += len(outs[u])
    return BusLayout(slots, index, unit_slots, n_out)
