"""The measurement table: every aiding measurement of a log as scalar rows, sorted by epoch.

Kinds (``KIND_*``) select the measurement model in the compiled filter; ``par`` holds the
per-row model parameters (layout per kind in each aiding module).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

KIND_POSITION = 0  # coil-centre horizontal position along a site unit vector
KIND_VELOCITY = 1  # coil-centre velocity along a site unit vector
KIND_TURN = 2  # coil-centre velocity across the heading (sweep turn)
KIND_RATE = 3  # gyro output along a body axis (zero angular rate)
KIND_RANGE = 4  # slant range of a ground-distance sensor
KIND_MAG = 5  # magnetic heading
KIND_TILT = 6  # the horizontal attitude error (re-levelling after an IMU gap)
N_PAR = 9


@dataclass(frozen=True)
class Rows:
    """Scalar measurement rows.

    Attributes
    ----------
    epoch : (M,) int -- IMU sample index the row is fused at (>= 1).
    group : (M,) int -- rows of one group are gated together (any rejected -> all rejected).
    source : (M,) int -- :data:`sweepmap.navigation.config.SOURCES` index.
    kind : (M,) int -- ``KIND_*``.
    z : (M,) float -- measured value (unit of the kind).
    r : (M,) float -- measurement noise variance.
    par : (M, N_PAR) float -- model parameters.
    time : (M,) float, s -- the measurement's own time stamp.
    """

    epoch: IntArray
    group: IntArray
    source: IntArray
    kind: IntArray
    z: FloatArray
    r: FloatArray
    par: FloatArray
    time: FloatArray

    def __len__(self) -> int:
        return len(self.epoch)


def empty_rows() -> Rows:
    """A table with no rows."""
    i = np.zeros(0, dtype=np.int64)
    f = np.zeros(0)
    return Rows(i, i, i, i, f, f, np.zeros((0, N_PAR)), f)


def make_rows(
    epoch: IntArray,
    group: IntArray,
    source: int,
    kind: int,
    z: FloatArray,
    r: FloatArray,
    par: FloatArray,
    time: FloatArray,
) -> Rows:
    """Rows of one source; ``group`` numbers are local (made unique by :func:`concatenate`)."""
    m = len(epoch)
    full = np.zeros((m, N_PAR))
    if m:
        full[:, : par.shape[1]] = par
    return Rows(
        np.asarray(epoch, np.int64),
        np.asarray(group, np.int64),
        np.full(m, source, np.int64),
        np.full(m, kind, np.int64),
        np.asarray(z, float),
        np.asarray(r, float),
        full,
        np.asarray(time, float),
    )


def concatenate(tables: list[Rows]) -> Rows:
    """All rows, stably sorted by epoch, with globally unique consecutive group ids."""
    tables = [t for t in tables if len(t)]
    if not tables:
        return empty_rows()
    groups = []
    offset = 0
    for t in tables:
        groups.append(t.group - t.group.min() + offset)
        offset = int(groups[-1].max()) + 1
    epoch = np.concatenate([t.epoch for t in tables])
    group = np.concatenate(groups)
    order = np.lexsort((group, epoch))
    return Rows(
        epoch[order],
        group[order],
        np.concatenate([t.source for t in tables])[order],
        np.concatenate([t.kind for t in tables])[order],
        np.concatenate([t.z for t in tables])[order],
        np.concatenate([t.r for t in tables])[order],
        np.concatenate([t.par for t in tables])[order],
        np.concatenate([t.time for t in tables])[order],
    )


def nearest_epoch(imu_time: FloatArray, t: FloatArray) -> IntArray:
    """Index of the IMU sample nearest to each time, clipped to [1, N-1]."""
    idx = np.searchsorted(imu_time, t)
    idx = np.clip(idx, 1, len(imu_time) - 1)
    left = np.clip(idx - 1, 0, len(imu_time) - 1)
    use_left = np.abs(imu_time[left] - t) < np.abs(imu_time[idx] - t)
    return np.asarray(np.maximum(np.where(use_left, left, idx), 1), dtype=np.int64)
