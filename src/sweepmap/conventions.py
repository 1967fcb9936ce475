"""Frames, units, column names and quaternion order: the one place that defines them.

Everything here is mirrored in ``docs/conventions.md``. This module imports nothing from the
package.

Frames
------
body (suffix ``_b``)
    The search head. Origin at the coil centre in the coil plane; x forward (away from the
    operator, along the handle), y left, z up (normal to the coil plane, away from the ground).
site (suffix ``_n``)
    Local level east-north-up. Coordinates are named ``easting``, ``northing``, ``upward``;
    ``upward = 0`` is the mean ground surface. x/y/z never name site axes.
imu (suffix ``_i``)
    The IMU's own sensor axes; ``[imu] rotation`` in session.toml is ``quat_bi`` (IMU to body).

Quaternions are scalar-first ``(w, x, y, z)``. A name ``quat_ab`` rotates vectors from frame b
into frame a: ``v_a = quat_ab * v_b * conj(quat_ab)``; ``quat_nb`` is body to site.

Units are SI and angles radians everywhere inside the package; degrees appear only in files
(fields ending ``_deg``) and in printed output.
"""

from __future__ import annotations

import math
from typing import Final

SESSION_FORMAT: Final = "sweepmap-session/1"
SESSION_KINDS: Final = ("survey", "calibration", "lab-stand")

QUATERNION_ORDER: Final = ("w", "x", "y", "z")

# Physical constants (CODATA / WGS 84).
MU0: Final = 4e-7 * math.pi  # vacuum permeability [H/m]; the 2019 SI value differs by 1e-10
STANDARD_GRAVITY: Final = 9.80665  # [m/s^2], used only to recognise data logged in g
DEG: Final = math.pi / 180.0  # one degree in radians

# --- session tables -------------------------------------------------------------------------
TIME: Final = "time"
ACC_COLUMNS: Final = ("acc_x", "acc_y", "acc_z")
GYRO_COLUMNS: Final = ("gyro_x", "gyro_y", "gyro_z")
MAG_COLUMNS: Final = ("mag_x", "mag_y", "mag_z")
TEMPERATURE: Final = "temperature"
DETECTOR_COLUMNS: Final = ("re", "im")
RANGE_PREFIX: Final = "range_"
INCLINOMETER_COLUMNS: Final = ("pitch", "roll")
SITE_COLUMNS: Final = ("easting", "northing", "upward")
QUAT_COLUMNS: Final = ("qw", "qx", "qy", "qz")

# Table name -> required columns (optional ones are checked when present).
TABLES: Final = {
    "imu": (TIME, *ACC_COLUMNS, *GYRO_COLUMNS),
    "detector": (TIME, *DETECTOR_COLUMNS),
    "range": (TIME,),
    "inclinometer": (TIME, *INCLINOMETER_COLUMNS),
}
OPTIONAL_TABLES: Final = ("range", "inclinometer")
TABLE_SUFFIXES: Final = (".parquet", ".csv")

#: Units of every column the format names; the reader checks magnitudes against them.
UNITS: Final = {
    TIME: "s",
    **{c: "m/s^2" for c in ACC_COLUMNS},
    **{c: "rad/s" for c in GYRO_COLUMNS},
    **{c: "uT" for c in MAG_COLUMNS},
    TEMPERATURE: "degC",
    "re": "V",
    "im": "V",
    "pitch": "rad",
    "roll": "rad",
    "easting": "m",
    "northing": "m",
    "upward": "m",
}

TRUTH_TRAJECTORY_COLUMNS: Final = (TIME, *SITE_COLUMNS, *QUAT_COLUMNS)
MARKER_PASS_COLUMNS: Final = (TIME, "marker_id", "speed", "height", "lateral_offset")


def carrier_columns(frequency_hz: float) -> tuple[str, str]:
    """Column names of one carrier of a multi-carrier detector, ``re_<hz>``, ``im_<hz>``.

    Parameters
    ----------
    frequency_hz : float
        Carrier frequency [Hz], written as the nearest whole number.
    """
    hz = round(frequency_hz)
    return f"re_{hz}", f"im_{hz}"


def range_column(index: int) -> str:
    """Column name of ground-distance sensor ``index`` (0-based): ``range_<index>``."""
    return f"{RANGE_PREFIX}{index}"


# --- outputs (docs/outputs.md) --------------------------------------------------------------
TRAJECTORY_OUTPUT_COLUMNS: Final = (
    TIME,
    *SITE_COLUMNS,
    *QUAT_COLUMNS,
    "sd_easting",
    "sd_northing",
    "sd_upward",
)
MARKER_FIX_COLUMNS: Final = (
    TIME,
    "marker_id",
    "easting",
    "northing",
    "speed",
    "sd_along",
    "sd_across",
    "score",
)
TARGET_COLUMNS: Final = (
    "target_id",
    "rank",
    "easting",
    "northing",
    "depth",
    "sd_easting",
    "sd_northing",
    "sd_depth",
    "material",
    "diameter",
    "p_threat",
    "category",
)
MATERIAL_CLASSES: Final = ("ferrous", "non-ferrous", "unknown")
TARGET_CATEGORIES: Final = ("dig", "cannot-decide", "likely-clutter", "cannot-analyse")

# --- detector head conventions --------------------------------------------------------------
#: Detector output sign: ``re + i im = gain * exp(i phase) * (i * EMF)``. Multiplying the RX EMF
#: by ``i`` removes the ``-i omega`` of induction, so a lossless permeable object under the
#: sensitive zone reads positive real, a good conductor negative real (thesis section 5.1.1,
#: Figs 5.1-5.2). Time convention ``exp(+i omega t)``.
DETECTOR_SIGN_NOTE: Final = "re + i*im = gain * exp(i*phase) * i * EMF_rx"
