"""The thesis' electrolytic inclinometer as a device model (thesis section 5.2.3).

The EZ-TILT-2000-008's measured transfer corrections (eqs. 4-5) and cross-axis deviations
(eqs. 7-8), in degrees as published. The simulator applies them as the device's truth
(:func:`sweepmap.sim.sensors.inclinometer_readings`); the calibration fits the same model
(:mod:`sweepmap.calibration.inclinometer`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Monomials ``pitch^i roll^j`` of the cross-axis polynomial, in this order.
CROSS_TERMS: tuple[tuple[int, int], ...] = (
    (0, 0),
    (1, 0),
    (0, 1),
    (2, 0),
    (1, 1),
    (0, 2),
    (3, 0),
    (2, 1),
    (1, 2),
    (0, 3),
)

#: Eqs. 4-5, degrees in and out: ``angle_cor = a2 angle_nc^2 + a1 angle_nc + a0``; rows
#: (a2, a1, a0) of pitch and roll.
THESIS_TRANSFER_DEG: FloatArray = np.array([[0.001761, 1.031, 0.6138], [0.001761, 1.033, 0.2546]])

#: Eqs. 7-8, degrees: coefficients of :data:`CROSS_TERMS` of the pitch and roll deviations
#: (transfer-corrected minus reference); monomials the thesis does not list are 0.
THESIS_CROSS_AXIS_DEG: FloatArray = np.array(
    [
        [0.093, -0.081, -0.082, -0.002, -0.003, 0.0, 0.001, 0.0, 0.003, -0.0001],
        [0.273, 0.077, -0.050, -0.001, 0.001, -0.001, 0.0003, 0.003, 0.0, 0.0005],
    ]
)

#: Table 2: repeatability < 0.02 deg; range +-8 deg.
THESIS_NOISE_DEG = 0.02
THESIS_RANGE_DEG = 8.0


def cross_axis_deviation_deg(
    pitch_deg: ArrayLike, roll_deg: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Eqs. 7-8: the (pitch, roll) deviations [deg] at true angles [deg]."""
    p = np.asarray(pitch_deg, dtype=float)
    r = np.asarray(roll_deg, dtype=float)
    terms = np.stack([p**i * r**j for i, j in CROSS_TERMS], axis=-1)
    return terms @ THESIS_CROSS_AXIS_DEG[0], terms @ THESIS_CROSS_AXIS_DEG[1]


def transfer_correction_deg(raw_deg: ArrayLike, axis: int) -> FloatArray:
    """Eqs. 4-5 on raw readings [deg] of axis 0 (pitch) or 1 (roll)."""
    return np.asarray(np.polyval(THESIS_TRANSFER_DEG[axis], np.asarray(raw_deg, dtype=float)))


def inverse_transfer_deg(corrected_deg: ArrayLike, axis: int) -> FloatArray:
    """The raw reading [deg] whose eq. 4-5 correction is ``corrected_deg`` (the root of the
    quadratic nearest the identity)."""
    a2, a1, a0 = THESIS_TRANSFER_DEG[axis]
    c = a0 - np.asarray(corrected_deg, dtype=float)
    return np.asarray((-a1 + np.sqrt(a1**2 - 4.0 * a2 * c)) / (2.0 * a2))
