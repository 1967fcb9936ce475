"""Checks on the contents of session tables, each producing :class:`~sweepmap.types.Finding`.

Every check takes plain numpy arrays plus the file (and column) they came from, and returns a
list of findings; none raises for bad data. The session reader
(:func:`sweepmap.io.session.read_session`) runs them on every stream; the rules and thresholds
are listed in ``docs/session-format.md`` ("Validation") and as the constants below.

Rows are 0-based data rows (the CSV header is not counted).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Final

import numpy as np

from sweepmap.conventions import ACC_COLUMNS, GYRO_COLUMNS, MAG_COLUMNS, STANDARD_GRAVITY
from sweepmap.types import Finding, FloatArray

__all__ = [
    "ACC_G_BAND",
    "ACC_MILLI_G_ABOVE",
    "ACC_PLAUSIBLE_BAND",
    "GAP_FACTOR",
    "GYRO_DEG_P99",
    "MAG_GAUSS_BELOW",
    "MAG_NT_ABOVE",
    "MAG_ZERO_BELOW",
    "MAX_LISTED_GAPS",
    "SATURATION_RUN",
    "check_finite",
    "check_gaps",
    "check_imu_units",
    "check_inclinometer_units",
    "check_range_count",
    "check_saturation",
    "check_time",
    "gap_rows",
    "median_period",
    "validate_session",
]

#: A gap is a time step longer than this many sample periods (median time step).
GAP_FACTOR: Final = 2.0
#: Gaps reported one by one; the rest are counted in one more warning.
MAX_LISTED_GAPS: Final = 5
#: Saturation: at least this many consecutive samples equal to the column maximum or minimum.
SATURATION_RUN: Final = 3
#: One run this long at the extreme is a clip on its own; shorter runs must recur (a smooth
#: peak of a quantised reading can dwell a few samples on its top code by chance).
SATURATION_LONG_RUN: Final = 10
#: Median |acc| [file units] in this band: the accelerometer is logged in g.
ACC_G_BAND: Final = (0.5, 2.0)
#: Median |acc| above this: milli-g or raw ADC counts.
ACC_MILLI_G_ABOVE: Final = 100.0
#: Median |acc| outside this band (and not g, mg or counts): implausible m/s^2.
ACC_PLAUSIBLE_BAND: Final = (5.0, 20.0)
#: 99th percentile of |gyro| [file units] above this (about 2000 deg/s): logged in deg/s.
GYRO_DEG_P99: Final = 35.0
#: Median |mag| [file units] below this: reads zero (dead or absent magnetometer).
MAG_ZERO_BELOW: Final = 1e-3
#: Median |mag| below this (Earth's field is 0.25-0.65 G): logged in gauss.
MAG_GAUSS_BELOW: Final = 2.0
#: Median |mag| above this (Earth's field is 25000-65000 nT): logged in nT.
MAG_NT_ABOVE: Final = 2000.0


def _row(i: int | np.integer) -> int:
    return int(i)


def check_time(time: FloatArray, file: str, column: str = "time") -> list[Finding]:
    """Errors for a time column that is not finite, not sorted or has repeated values.

    Rules
    -----
    - any NaN or inf: one error at the first such row (order checks are then skipped);
    - a decrease, ``time[i] < time[i-1]``: one error at the first such ``i``;
    - a repeated value, ``time[i] == time[j]`` for some ``j < i``: one error at the smallest
      such ``i`` (for sorted times, the second of two equal neighbours).

    Parameters
    ----------
    time : (N,) float
    file : str
        File name for the findings.
    column : str
        Column name for the findings.
    """
    t = np.asarray(time, dtype=np.float64)
    out: list[Finding] = []
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        out.append(
            Finding(
                "error",
                file,
                f"time must be finite: {bad.size} NaN/inf value(s), the first "
                f"({float(t[bad[0]])!r}) in this row",
                column,
                _row(bad[0]),
            )
        )
        return out
    if t.size < 2:
        return out
    dec = np.flatnonzero(np.diff(t) < 0)
    if dec.size:
        i = _row(dec[0] + 1)
        out.append(
            Finding(
                "error",
                file,
                f"time decreases ({float(t[i - 1])!r} -> {float(t[i])!r}); {dec.size} "
                "decrease(s) in all: rows must be sorted by time",
                column,
                i,
            )
        )
    order = np.argsort(t, kind="stable")
    ts = t[order]
    later = order[1:][ts[1:] == ts[:-1]]
    if later.size:
        i = _row(later.min())
        first = _row(np.flatnonzero(t == t[i])[0])
        out.append(
            Finding(
                "error",
                file,
                f"duplicated timestamp {float(t[i])!r} (already at row {first}); "
                f"{later.size} repeated value(s) in all",
                column,
                i,
            )
        )
    return out


def median_period(time: FloatArray) -> float | None:
    """Median time step [s] of a sorted time column, or None with fewer than 2 finite samples."""
    t = np.asarray(time, dtype=np.float64)
    t = t[np.isfinite(t)]
    if t.size < 2:
        return None
    return float(np.median(np.diff(t)))


def gap_rows(time: FloatArray, factor: float = GAP_FACTOR) -> np.ndarray:
    """Rows ``i`` (0-based) that follow a gap: ``time[i] - time[i-1] > factor * median step``.

    Returns an empty array when the time column is too short or not strictly increasing and
    finite (check those with :func:`check_time` first).
    """
    t = np.asarray(time, dtype=np.float64)
    if t.size < 3 or not np.all(np.isfinite(t)):
        return np.zeros(0, dtype=np.int64)
    d = np.diff(t)
    if np.any(d <= 0):
        return np.zeros(0, dtype=np.int64)
    period = float(np.median(d))
    return np.flatnonzero(d > factor * period) + 1


def check_gaps(time: FloatArray, file: str, column: str = "time") -> list[Finding]:
    """Warnings for gaps longer than :data:`GAP_FACTOR` sample periods.

    The sample period is the median time step. Each of the first :data:`MAX_LISTED_GAPS` gaps
    gives a warning at the first row after the gap, with the gap length in seconds and in
    periods; one further warning counts the rest.
    """
    rows = gap_rows(time)
    if rows.size == 0:
        return []
    t = np.asarray(time, dtype=np.float64)
    period = float(np.median(np.diff(t)))
    out = []
    for i in rows[:MAX_LISTED_GAPS]:
        gap = float(t[i] - t[i - 1])
        out.append(
            Finding(
                "warning",
                file,
                f"gap of {gap:.6g} s ({gap / period:.1f} sample periods of {period:.6g} s) "
                f"before this row (after time {float(t[i - 1])!r})",
                column,
                _row(i),
            )
        )
    if rows.size > MAX_LISTED_GAPS:
        out.append(
            Finding(
                "warning",
                file,
                f"{rows.size} gaps in all ({rows.size - MAX_LISTED_GAPS} more after the ones "
                f"listed), the last before row {int(rows[-1])}",
                column,
            )
        )
    return out


def check_finite(
    values: FloatArray, file: str, column: str, allow_nan: bool = False
) -> list[Finding]:
    """Error at the first NaN or inf of a data column.

    With ``allow_nan`` (range columns, where NaN means no return) only inf is an error.
    """
    v = np.asarray(values, dtype=np.float64)
    bad = np.flatnonzero(np.isinf(v) if allow_nan else ~np.isfinite(v))
    if bad.size == 0:
        return []
    what = "inf" if allow_nan else "NaN/inf"
    hint = " (NaN, meaning no return, is allowed here; inf is not)" if allow_nan else ""
    return [
        Finding(
            "error",
            file,
            f"{bad.size} {what} value(s), the first ({float(v[bad[0]])!r}) in this row{hint}",
            column,
            _row(bad[0]),
        )
    ]


def _runs(mask: np.ndarray, min_run: int) -> list[tuple[int, int]]:
    """(start, length) of every run of at least ``min_run`` True values."""
    padded = np.concatenate(([0], mask.astype(np.int8), [0]))
    edges = np.diff(padded)
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return [(int(a), int(b - a)) for a, b in zip(starts, ends, strict=True) if b - a >= min_run]


def check_saturation(
    values: FloatArray, file: str, column: str, min_run: int = SATURATION_RUN
) -> list[Finding]:
    """Warning when the column sits at its own maximum or minimum, as a clipped sensor does.

    Rule: runs of at least ``min_run`` consecutive samples exactly equal to the column's
    maximum (or minimum) over its finite values, at least two of them or one of at least
    :data:`SATURATION_LONG_RUN` samples, are taken for a clipped sensor (a sensor that clips
    does so whenever the motion exceeds its range; one short dwell on the top code is the
    chance peak of a quantised reading). One warning per extreme, at the first row of the
    first such run. Constant columns (max == min) are not reported.
    """
    v = np.asarray(values, dtype=np.float64)
    finite = v[np.isfinite(v)]
    if finite.size < min_run:
        return []
    lo, hi = float(finite.min()), float(finite.max())
    if lo == hi:
        return []
    out = []
    for extreme, label in ((hi, "maximum"), (lo, "minimum")):
        at = v == extreme
        runs = _runs(at, min_run)
        if not runs or (len(runs) < 2 and runs[0][1] < SATURATION_LONG_RUN):
            continue
        start, length = runs[0]
        out.append(
            Finding(
                "warning",
                file,
                f"{length} consecutive samples at the column {label} {extreme!r} "
                f"({len(runs)} such run(s), {int(at.sum())} samples at that value in all): "
                "the sensor looks saturated (clipped) there",
                column,
                start,
            )
        )
    return out


def _norms(x: FloatArray | None) -> FloatArray:
    if x is None:
        return np.zeros(0)
    with np.errstate(over="ignore", invalid="ignore"):
        n = np.linalg.norm(np.asarray(x, dtype=np.float64), axis=1)
    return n[np.isfinite(n)]


def check_imu_units(
    acc: FloatArray | None,
    gyro: FloatArray | None,
    mag: FloatArray | None,
    file: str,
) -> list[Finding]:
    """Warnings for IMU magnitudes that do not fit SI units (for ``[imu] units = "si"``).

    Rules (norms per row, finite rows only)
    ----------------------------------------
    acc, m = median |acc|:
        ``0.5 <= m <= 2``: logged in g (multiply by 9.80665); ``m > 100``: milli-g or raw
        counts; otherwise outside ``5..20``: not near 9.81 m/s^2.
    gyro, p = 99th percentile of |gyro|:
        ``p > 35`` rad/s (about 2000 deg/s, the largest usual MEMS range): logged in deg/s.
    mag, m = median |mag| (Earth's field is about 20-70 uT):
        ``m < 0.001``: reads zero; ``m < 2``: gauss (multiply by 100); ``m > 2000``: nT
        (divide by 1000).

    Parameters
    ----------
    acc, gyro, mag : (N, 3) float or None
    file : str
        The imu table's file name.
    """
    out: list[Finding] = []
    acc_n = _norms(acc)
    if acc_n.size:
        m = float(np.median(acc_n))
        msg = None
        if ACC_G_BAND[0] <= m <= ACC_G_BAND[1]:
            msg = (
                f"median |acc| is {m:.4g}, near 1: the accelerometer looks logged in g, not "
                f"m/s^2; multiply acc_x, acc_y, acc_z by {STANDARD_GRAVITY} (or set "
                '[imu] units = "counts" and calibrate)'
            )
        elif m > ACC_MILLI_G_ABOVE:
            msg = (
                f"median |acc| is {m:.6g}, far above 9.81 m/s^2: it looks like milli-g or raw "
                'ADC counts; convert to m/s^2, or set [imu] units = "counts" and calibrate'
            )
        elif not ACC_PLAUSIBLE_BAND[0] <= m <= ACC_PLAUSIBLE_BAND[1]:
            msg = (
                f"median |acc| is {m:.4g} m/s^2, not near gravity (9.81): check the "
                "accelerometer's units and scale"
            )
        if msg:
            out.append(Finding("warning", file, msg, ", ".join(ACC_COLUMNS)))
    gyro_n = _norms(gyro)
    if gyro_n.size:
        p = float(np.percentile(gyro_n, 99))
        if p > GYRO_DEG_P99:
            out.append(
                Finding(
                    "warning",
                    file,
                    f"99th percentile of |gyro| is {p:.4g}, above {GYRO_DEG_P99:g} rad/s (about "
                    "2000 deg/s): the gyroscope looks logged in deg/s; multiply gyro_x, gyro_y, "
                    f"gyro_z by pi/180 = {math.pi / 180:.10g}",
                    ", ".join(GYRO_COLUMNS),
                )
            )
    mag_n = _norms(mag)
    if mag_n.size:
        m = float(np.median(mag_n))
        msg = None
        if m < MAG_ZERO_BELOW:
            msg = (
                f"median |mag| is {m:.3g}: the magnetometer reads zero (Earth's field is about "
                "20-70 uT); check it or drop the mag columns"
            )
        elif m < MAG_GAUSS_BELOW:
            msg = (
                f"median |mag| is {m:.4g}, below {MAG_GAUSS_BELOW:g} (Earth's field is about "
                "0.25-0.65 G, 20-70 uT): the magnetometer looks logged in gauss; multiply "
                "mag_x, mag_y, mag_z by 100 (by 1000 if in mT)"
            )
        elif m > MAG_NT_ABOVE:
            msg = (
                f"median |mag| is {m:.6g}, above {MAG_NT_ABOVE:g} (Earth's field is about "
                "25000-65000 nT, 20-70 uT): the magnetometer looks logged in nT; divide mag_x, "
                "mag_y, mag_z by 1000"
            )
        if msg:
            out.append(Finding("warning", file, msg, ", ".join(MAG_COLUMNS)))
    return out


def check_inclinometer_units(values: FloatArray, file: str, column: str) -> list[Finding]:
    """Warning when an inclinometer angle exceeds pi in magnitude (it looks like degrees)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return []
    worst = float(np.max(np.abs(v)))
    if worst <= math.pi:
        return []
    return [
        Finding(
            "warning",
            file,
            f"|{column}| reaches {worst:.4g}, beyond pi: the angle looks logged in degrees; "
            f"multiply by pi/180 = {math.pi / 180:.10g}",
            column,
            _row(np.flatnonzero(np.abs(np.asarray(values)) == worst)[0]),
        )
    ]


def check_range_count(n_columns: int, n_sensors: int, file: str) -> list[Finding]:
    """Warning when the range table's ``range_<k>`` columns and ``[[range_sensor]]`` disagree."""
    if n_columns == n_sensors:
        return []
    return [
        Finding(
            "warning",
            file,
            f"{n_columns} range column(s) but {n_sensors} [[range_sensor]] entr"
            f"{'y' if n_sensors == 1 else 'ies'} in session.toml: each range_<k> column needs "
            "the k-th [[range_sensor]] (position_m, direction)",
        )
    ]


def validate_session(path: str | Path) -> list[Finding]:
    """All findings for the session at ``path`` (errors and warnings); never raises.

    See :func:`sweepmap.io.session.validate_session`.
    """
    from sweepmap.io.session import validate_session as _validate  # session imports this module

    return _validate(path)
