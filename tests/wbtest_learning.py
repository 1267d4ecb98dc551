"""Stand-ins for the learning layer's unit tests: a ResultSink on an h5py file and a
tracking-like controller with a synthetic ICP response (no FMUs, no simulation)."""
from __future__ import annotations

import h5py
import numpy as np

from icpwb.control.reference import PulseShape
from icpwb.control.tracking import Period


class _Column:
    """One float dataset growing along its first axis; each append is flushed."""

    def __init__(self, parent: h5py.Group, name: str, unit: str, row_shape: tuple = (), dtype: str = "f8"):
        self.ds = parent.create_dataset(name, shape=(0, *row_shape), maxshape=(None, *row_shape),
                                        dtype=dtype)
        self.ds.attrs["unit"] = unit

    def append(self, value) -> None:
        n = len(self.ds)
        self.ds.resize(n + 1, axis=0)
        self.ds[n] = value
        self.ds.flush()


class _Table:
    def __init__(self, group: h5py.Group, cols: list[tuple]):
        self.cols = [_Column(group, c[0], c[1], dtype=c[2] if len(c) > 2 else "f8") for c in cols]

    def append(self, row) -> None:
        assert len(row) == len(self.cols)
        for c, v in zip(self.cols, row):
            c.append(v)


class _Scalars:
    def __init__(self, group: h5py.Group, names: list[tuple[str, str]]):
        self.group = group
        for name, unit in names:
            group.create_dataset(name, data=[np.nan]).attrs["unit"] = unit

    def set(self, name: str, value: float) -> None:
        self.group[name][0] = value
        self.group[name].flush()


class H5Sink:
    """A stand-in for the recorder's ResultSink methods on an h5py file: a table is a
    group with one 1-D dataset per column (float64 unless typed) (attribute `unit`, `attrs` on the group),
    scalars a group of shape-(1,) datasets (NaN until set), an array one dataset of shape
    (rows, *row_shape)."""

    def __init__(self, f: h5py.File):
        self.f = f

    def table(self, path, cols, attrs=None):
        group = self.f.require_group(path)
        group.attrs.update(attrs or {})
        return _Table(group, cols)

    def scalars(self, path, names):
        return _Scalars(self.f.require_group(path), names)

    def array(self, path, row_shape, unit):
        parent, _, name = path.rpartition("/")
        return _Column(self.f.require_group(parent), name, unit, tuple(row_shape))


class FakeTracking:
    """The interface the learning loop drives (shape, pending, request_shape, on_period,
    dt, measurements, actuators, log_channels, summary, reset, step): a beat every
    second, the disturbance memory settled from the second beat after a shape change."""

    dt = 0.01
    shape: PulseShape  # set in __init__, declared here: the class satisfies LearnableController
    pending: PulseShape | None
    on_period: object
    measurements = ["Drive.position", "Brain.ecg"]
    actuators = ["Drive.current"]
    log_channels = [("setpoint_mm", "mm")]
    references = {"position": "setpoint_mm"}

    def __init__(self):
        self.shape, self.pending, self.on_period, self.resets = PulseShape(), None, None, 0

    def reset(self, ctx) -> None:
        self.k, self.beat, self.fresh = -1, 0, True
        self.resets += 1

    def request_shape(self, shape: PulseShape) -> None:
        self.pending = shape

    def step(self, t, y, u, log) -> None:
        self.k += 1
        if self.k and self.k % 100 == 0:
            self.on_period(Period(self.beat, t - 1.0, t, self.shape, 0.05 if self.fresh else 0.001))
            self.fresh = self.pending is not None
            if self.pending is not None:
                self.shape, self.pending = self.pending, None
            self.beat += 1
        u[0], log[0] = 0.0, self.shape.magnitude_mm

    def summary(self) -> dict:
        return {"kind": "fake", "beats": self.beat}


def icp(t: float, shape: PulseShape) -> float:
    """15 mmHg, 1 mmHg peak-to-peak at rest, amplified by the pulse: doubled at a delay of
    0.08 s and a magnitude of 0.83 mm."""
    gain = 1.2 * shape.magnitude_mm * np.exp(-((shape.delay_s - 0.08) / 0.06) ** 2)
    return 15.0 + 0.5 * (1.0 + gain) * np.sin(2 * np.pi * t)


def drive(ctrl, tracking: FakeTracking, seconds: float = 200.0, signal=icp) -> None:
    """Step `ctrl` as the master would, until it finishes; `signal(t, shape)`: the ICP."""
    y, u, log = np.zeros(len(ctrl.measurements)), np.zeros(1), np.zeros(len(ctrl.log_channels))
    for k in range(int(round(seconds / tracking.dt))):
        t = k * tracking.dt
        y[-1] = signal(t, tracking.shape)
        ctrl.step(t, y, u, log)
        if ctrl.finished:
            return
