"""What a marker pass tells about the head's position: a precise line, not a point.

A double-D head senses a small object mostly through where the object lies along the head's
sweep direction (body y, across the D's); its response is nearly even in the object's
position along the shaft (body x, the chord axis), so the lateral offset of a marker pass is
weakly observable and its sign is ambiguous (docs/markers.md). When the operator stands
behind the line the head is yawed at the markers (about 22 deg at 0.5 m along the line, 1.2 m
in front of the operator), and that ambiguity leaks into the along-axis position: each
imprint pins the coil centre to a *line* through it along the head's own x axis, precisely,
and only loosely to a point on that line. This module turns a fitted fix into that line:
the fix is moved along the line to where it crosses the marker axis (the one point that does
not depend on the ambiguous lateral offset) and its covariance is built in the line's own
axes -- ``sd_normal`` across the line from the fit, ``hypot(|lateral|, sd_lateral)`` along it
-- then expressed as ``sd_along``, ``sd_across`` and their ``correlation`` in the marker frame
(:class:`sweepmap.types.MarkerFixes`). Hand-written: no library models a marker imprint.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from sweepmap import rotations
from sweepmap.types import FloatArray, MarkerFixes, MarkerSpec, NavTrajectory

#: Lines within this angle of the marker axis [rad] cannot be intersected with it reliably;
#: such fixes keep their fitted position (a head yawed by 80 deg does not happen in a sweep).
MIN_LINE_ANGLE = np.radians(10.0)


def head_x_angle(motion: NavTrajectory, time: FloatArray) -> FloatArray:
    """(N,) angle of the head's body x axis on the ground [rad, counter-clockwise from +east]
    at ``time``, from the attitude of ``motion`` (nearest sample)."""
    k = np.clip(np.searchsorted(motion.time, time), 0, len(motion.time) - 1)
    r_nb = rotations.as_matrix(motion.quat_nb[k])
    x_n = r_nb[:, :, 0]
    return np.asarray(np.arctan2(x_n[:, 1], x_n[:, 0]), dtype=float)


def fixes_on_sweep_lines(
    fixes: MarkerFixes, motion: NavTrajectory, markers: Sequence[MarkerSpec]
) -> MarkerFixes:
    """Re-express fitted marker fixes as a precise line plus a loose point on it.

    Parameters
    ----------
    fixes : MarkerFixes
        As fitted (:func:`sweepmap.markers.detect_markers` with a motion prior): the coil
        centre crossed the marker's centre line at ``time`` with the signed fitted
        ``lateral_offset``; ``sd_along`` and ``correlation`` from the fit, ``sd_across``
        the fit's lateral sd (or ``hypot(lateral, sd)`` where the fix was put on the axis).
    motion : NavTrajectory
        The trajectory whose attitude the fit used (the head's yaw at each fix).
    markers : sequence of MarkerSpec
        The session's markers (centres).

    Returns
    -------
    MarkerFixes
        The same passes; ``position_n`` on the marker axis (moved along the head's x line
        from the fitted point), ``sd_along``, ``sd_across``, ``correlation`` of the line
        covariance ``s_n^2 n n^T + s_t^2 t t^T`` (t along the head's x on the ground, n normal
        to it; ``s_n`` the fit's sd across the line, ``s_t = hypot(lateral, sd_lateral) /
        |sin(t, axis)|`` along it); ``lateral_offset`` 0 for the moved fixes.
    """
    n = len(fixes)
    if n == 0:
        return fixes
    by_id = {m.id: m for m in markers}
    centre = np.array([[by_id[str(i)].easting, by_id[str(i)].northing] for i in fixes.marker_id])
    u = np.column_stack([np.cos(fixes.axis), np.sin(fixes.axis)])
    w = np.column_stack([-u[:, 1], u[:, 0]])
    lat = np.asarray(fixes.lateral_offset, float)
    on_axis = np.einsum("ij,ij->i", fixes.position_n - centre, w) == 0.0
    # the fit's own (along, across) covariance at the fitted point
    corr = fixes.correlation if fixes.correlation is not None else np.zeros(n)
    c_aa = fixes.sd_along**2
    c_ac = corr * fixes.sd_along * fixes.sd_across
    c_ll = np.where(
        on_axis & (lat != 0.0), np.maximum(fixes.sd_across**2 - lat**2, 1e-8), fixes.sd_across**2
    )
    theta = head_x_angle(motion, fixes.time) - fixes.axis  # head x in the marker frame
    t = np.column_stack([np.cos(theta), np.sin(theta)])  # its (along, across) components
    nrm = np.column_stack([-t[:, 1], t[:, 0]])
    s_n2 = nrm[:, 0] ** 2 * c_aa + 2 * nrm[:, 0] * nrm[:, 1] * c_ac + nrm[:, 1] ** 2 * c_ll
    steep = np.abs(t[:, 1]) > np.sin(MIN_LINE_ANGLE)
    # from the fitted point (0, lat) along t to the axis (across = 0)
    step = np.where(steep, -lat / np.where(steep, t[:, 1], 1.0), 0.0)
    along_new = step * t[:, 0]
    lat_new = np.where(steep, 0.0, lat)
    position = centre + along_new[:, None] * u + lat_new[:, None] * w
    s_t2 = (lat**2 + c_ll) / np.maximum(t[:, 1] ** 2, np.sin(MIN_LINE_ANGLE) ** 2)
    cov_aa = np.where(steep, s_n2 * nrm[:, 0] ** 2 + s_t2 * t[:, 0] ** 2, c_aa)
    cov_cc = np.where(steep, s_n2 * nrm[:, 1] ** 2 + s_t2 * t[:, 1] ** 2, fixes.sd_across**2)
    cov_ac = np.where(steep, s_n2 * nrm[:, 0] * nrm[:, 1] + s_t2 * t[:, 0] * t[:, 1], c_ac)
    sd_along, sd_across = np.sqrt(cov_aa), np.sqrt(cov_cc)
    speed = np.asarray(fixes.speed, float)
    return MarkerFixes(
        time=fixes.time,
        marker_id=fixes.marker_id,
        position_n=position,
        axis=fixes.axis,
        speed=speed,
        lateral_offset=lat_new,
        height=fixes.height,
        # the fix is a position at a time: its time carries no separate uncertainty
        sd_time=np.zeros(n),
        sd_along=sd_along,
        sd_across=sd_across,
        sd_speed=fixes.sd_speed,
        score=fixes.score,
        correlation=np.clip(cov_ac / (sd_along * sd_across), -0.999, 0.999),
        sd_height=fixes.sd_height,
    )


#: Neighbouring fixes within this time [s] are compared through the prior's relative motion.
CONSISTENCY_WINDOW_S = 3.0
#: Largest disagreement [m] between two fixes' separation and the prior's displacement; the
#: markers of a site are >= 0.5 m apart, the unaided prior drifts a few cm in 3 s.
CONSISTENCY_TOLERANCE_M = 0.25


def consistent(
    fixes: MarkerFixes,
    motion: NavTrajectory,
    window_s: float = CONSISTENCY_WINDOW_S,
    tolerance_m: float = CONSISTENCY_TOLERANCE_M,
) -> NDArray[np.bool_]:
    """(N,) True for the fixes that agree with their neighbours in time.

    A wrongly identified marker puts its fix a marker separation (>= 0.5 m) away from the
    truth; the prior's relative motion over a few seconds is good to a few cm even when its
    absolute position has drifted far. Two fixes ``j, k`` within ``window_s`` agree when
    ``|(p_k - p_j) - (prior(t_k) - prior(t_j))| < tolerance_m`` (horizontal). A fix is kept
    unless more of its neighbours disagree with it than agree (a fix with no neighbour is
    kept: nothing contradicts it).
    """
    n = len(fixes)
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    prior = np.column_stack(
        [np.interp(fixes.time, motion.time, motion.position_n[:, k]) for k in range(2)]
    )
    for k in range(n):
        near = np.flatnonzero((np.abs(fixes.time - fixes.time[k]) < window_s) & (np.arange(n) != k))
        if len(near) == 0:
            continue
        r = (fixes.position_n[k] - fixes.position_n[near]) - (prior[k] - prior[near])
        bad = np.hypot(r[:, 0], r[:, 1]) >= tolerance_m
        keep[k] = bad.sum() <= (~bad).sum()
    return keep


def crossings(
    trajectory: NavTrajectory, markers: Sequence[MarkerSpec], max_lateral_m: float
) -> int:
    """How many times the coil centre of ``trajectory`` crosses a marker: its along-axis
    coordinate changes sign within ``max_lateral_m`` of the marker across the axis (the
    passes a marker stage could fix on that trajectory)."""
    p = np.asarray(trajectory.position_n, float)[:, :2]
    n = 0
    for mk in markers:
        u = np.array([np.cos(mk.axis), np.sin(mk.axis)])
        d = p - np.array([mk.easting, mk.northing])
        along, across = d @ u, d @ np.array([-u[1], u[0]])
        k = np.flatnonzero(np.sign(along[1:]) != np.sign(along[:-1]))
        n += int(np.sum(np.abs(across[k]) <= max_lateral_m))
    return n
