"""The /learning group of a run file: its one definition, for the writer and the report.

Each table is a dataclass whose unit-tagged fields are its columns. The learning loop
writes through a `ResultSink` while the run goes on (icpwb.cosim.plugins), so a killed run
keeps every finished iteration:

    /learning/iterations/<column>  a row per finished iteration (`IterationRow`);
                                   attributes: energy, delay_bounds, magnitude_bounds
    /learning/periods/<column>     a row per beat of the learning phase (`PeriodRow`)
    /learning/posterior/<column>   a row per GP snapshot (`PosteriorRow`); attributes:
                                   the grids grid_delay_s, grid_magnitude_mm
    /learning/posterior/<surface>  (snapshots, magnitudes, delays) per `Posterior` field
    /learning/info/<name>          scalars (`Info`), NaN until known
"""
from __future__ import annotations

from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, ClassVar

import h5py
import numpy as np

GRIDS = ("grid_delay_s", "grid_magnitude_mm")  # attributes of PosteriorRow.PATH
NAN = float("nan")


def col(unit: str, default: Any = MISSING) -> Any:
    return field(default=default, metadata={"unit": unit})


def columns(table: type) -> list[tuple[str, str]]:
    """(name, unit) of the columns of a table dataclass."""
    return [(f.name, f.metadata["unit"]) for f in fields(table) if "unit" in f.metadata]


def typed_columns(table: type) -> list[tuple[str, str, str]]:
    """(name, unit, dtype) of the columns: int fields (counts, flags) are stored as int64."""
    return [(f.name, f.metadata["unit"], "i8" if f.type in (int, "int") else "f8")
            for f in fields(table) if "unit" in f.metadata]


@dataclass
class IterationRow:
    PATH: ClassVar[str] = "learning/iterations"
    iteration: int = col("1")
    delay_s: float = col("s")
    magnitude_mm: float = col("mm")
    start_s: float = col("s")  # the reference was requested
    J: float = col("1", NAN)
    settle_periods: int = col("1", 0)
    counted_periods: int = col("1", 0)
    settled: int = col("1", 1)
    end_s: float = col("s", NAN)
    p2p_mmHg: float = col("mmHg", NAN)
    mean_mmHg: float = col("mmHg", NAN)
    # the rest of the pulse applied (learnt or the scenario's reference)
    rise_s: float = col("s", NAN)
    up_s: float = col("s", NAN)
    fall_s: float = col("s", NAN)
    neg_magnitude_mm: float = col("mm", NAN)
    rest_mean_mmHg: float = col("mmHg", NAN)  # the rest just before: J's mean term's reference


@dataclass
class PeriodRow:
    PATH: ClassVar[str] = "learning/periods"
    start_s: float = col("s")
    end_s: float = col("s")
    iteration: int = col("1")
    counted: int = col("1")
    convergence_mm: float = col("mm")
    mean_mmHg: float = col("mmHg")
    p2p_mmHg: float = col("mmHg")
    J: float = col("1")


@dataclass
class PosteriorRow:
    PATH: ClassVar[str] = "learning/posterior"
    after_iteration: int = col("1")  # evaluations the GP was fitted on
    next_delay_s: float = col("s")  # the point asked next
    next_magnitude_mm: float = col("mm")


@dataclass
class Posterior:
    """A GP over the grid, in units of J: arrays of shape (len(magnitudes), len(delays)),
    stored under PosteriorRow.PATH."""

    mean: np.ndarray = col("1")
    std: np.ndarray = col("1")
    acquisition: np.ndarray = col("1")  # mean + beta * std


@dataclass
class Info:
    PATH: ClassVar[str] = "learning/info"
    beta: float = col("1", NAN)
    cost_lambda: float = col("1", NAN)
    n_random: float = col("1", NAN)
    epsilon_mm: float = col("mm", NAN)
    periods_per_iteration: float = col("1", NAN)
    baseline_start_s: float = col("s", NAN)
    baseline_end_s: float = col("s", NAN)
    baseline_mean_mmHg: float = col("mmHg", NAN)
    baseline_p2p_mmHg: float = col("mmHg", NAN)
    baseline_amp_mmHg: float = col("mmHg", NAN)  # AMP: first harmonic
    p2p_ref_mmHg: float = col("mmHg", NAN)
    theta_best_delay_s: float = col("s", NAN)
    theta_best_magnitude_mm: float = col("mm", NAN)
    J_best: float = col("1", NAN)
    rest_start_s: float = col("s", NAN)  # the rest beats measured before the final run
    rest_mean_mmHg: float = col("mmHg", NAN)
    rest_p2p_mmHg: float = col("mmHg", NAN)
    rest_amp_mmHg: float = col("mmHg", NAN)
    final_start_s: float = col("s", NAN)
    final_end_s: float = col("s", NAN)
    actuated_mean_mmHg: float = col("mmHg", NAN)
    actuated_p2p_mmHg: float = col("mmHg", NAN)
    actuated_amp_mmHg: float = col("mmHg", NAN)
    actuated_p2_p1: float = col("1", NAN)
    amplification: float = col("1", NAN)
    amplification_amp: float = col("1", NAN)
    max_mean_increase_pct: float = col("%", NAN)
    max_mean_increase_vs_rest_pct: float = col("%", NAN)


INFO_NAMES = frozenset(name for name, _ in columns(Info))


def _row(obj: Any, table: type) -> list[float]:
    return [float(getattr(obj, name)) for name, _ in columns(table)]


# ---------------------------------------------------------------------------- writing
class _Discard:
    def append(self, row) -> None:
        pass

    def set(self, name: str, value: float) -> None:
        pass


class NullSink:
    """A ResultSink that keeps nothing (a loop whose results no one asked for)."""

    def table(self, path, columns, attrs=None):
        return _Discard()

    def scalars(self, path, names):
        return _Discard()

    def array(self, path, row_shape, unit):
        return _Discard()


class LearningWriter:
    """Declares the /learning tables on a ResultSink; each call below reaches the file."""

    def __init__(self, sink: Any, facts: dict, grid_delay: np.ndarray, grid_magnitude: np.ndarray):
        self._iterations = sink.table(IterationRow.PATH, typed_columns(IterationRow), attrs=facts)
        self._periods = sink.table(PeriodRow.PATH, typed_columns(PeriodRow))
        self._posterior = sink.table(PosteriorRow.PATH, typed_columns(PosteriorRow),
                                     attrs=dict(zip(GRIDS, (grid_delay, grid_magnitude))))
        shape = (len(grid_magnitude), len(grid_delay))
        self._surfaces = {name: sink.array(f"{PosteriorRow.PATH}/{name}", row_shape=shape,
                                           unit=unit) for name, unit in columns(Posterior)}
        self._info = sink.scalars(Info.PATH, columns(Info))

    def iteration(self, it: IterationRow) -> None:
        self._iterations.append(_row(it, IterationRow))

    def period(self, row: PeriodRow) -> None:
        self._periods.append(_row(row, PeriodRow))

    def periods(self, rows: list[PeriodRow]) -> None:
        """Several period rows: one append of the block where the table takes blocks
        (`extend`, as the run file's tables do), else row by row."""
        extend = getattr(self._periods, "extend", None)
        if extend is None:
            for row in rows:
                self.period(row)
        elif rows:
            extend([_row(row, PeriodRow) for row in rows])

    def posterior(self, row: PosteriorRow, post: Posterior) -> None:
        for name, array in self._surfaces.items():
            array.append(np.asarray(getattr(post, name), float))
        self._posterior.append(_row(row, PosteriorRow))  # last: a row means a full snapshot

    def info(self, **values: float) -> None:
        for name, value in values.items():
            if name not in INFO_NAMES:
                raise KeyError(f"icpwb.learning.io.Info has no field '{name}'")
            self._info.set(name, float(value))


# ---------------------------------------------------------------------------- reading
def has_learning(f: h5py.File) -> bool:
    return isinstance(f.get(IterationRow.PATH), h5py.Group)


def read_table(f: h5py.File, table: type) -> Any:
    """`table` (a row class) holding one array per column, cut to the columns' common
    length (a live or killed file may have them a row apart); None when the table or a
    column without a default is missing (one with a default, added to the table after the
    file was written, reads as its default)."""
    group = f.get(table.PATH)
    if not isinstance(group, h5py.Group):
        return None
    defaults = {fl.name: fl.default for fl in fields(table) if fl.default is not MISSING}
    names = [name for name, _ in columns(table) if name in group]
    if any(name not in group and name not in defaults for name, _ in columns(table)) or not names:
        return None
    n = min(len(group[name]) for name in names)
    return table(**{name: np.asarray(group[name][:n], float) if name in group
                    else np.full(n, float(defaults[name])) for name, _ in columns(table)})


def read_info(f: h5py.File) -> Info:
    """The /learning/info scalars (NaN for those missing or never set)."""
    group = f.get(Info.PATH)
    values = {}
    if isinstance(group, h5py.Group):
        for name in INFO_NAMES & set(group):
            data = np.asarray(group[name][()], float).reshape(-1)
            values[name] = float(data[-1]) if data.size else NAN
    return Info(**values)


def read_posterior(f: h5py.File) -> tuple[np.ndarray, np.ndarray, PosteriorRow, Posterior] | None:
    """(delay grid, magnitude grid, rows, surfaces) of the GP snapshots complete in every
    dataset; None when there are none."""
    rows, group = read_table(f, PosteriorRow), f.get(PosteriorRow.PATH)
    surfaces = [name for name, _ in columns(Posterior)]
    if rows is None or any(g not in group.attrs for g in GRIDS) or \
            any(name not in group for name in surfaces):
        return None
    n = min([len(rows.after_iteration)] + [len(group[name]) for name in surfaces])
    if not n:
        return None
    rows = replace(rows, **{name: values[:n] for name, values in vars(rows).items()})
    post = Posterior(**{name: group[name][:n] for name in surfaces})
    return (*(np.asarray(group.attrs[g], float) for g in GRIDS), rows, post)
