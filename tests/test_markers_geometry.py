"""A marker pass pins the coil centre to a line along the head's x axis (markers/geometry.py)."""

from __future__ import annotations

import math

import numpy as np

from sweepmap import rotations
from sweepmap.markers.geometry import fixes_on_sweep_lines
from sweepmap.types import MarkerFixes, MarkerSpec, NavTrajectory

MARKER = MarkerSpec("M1", "FeAlFeAl", 0.05, easting=0.5, northing=0.2, axis=0.3)


def _motion(yaw: float) -> NavTrajectory:
    t = np.linspace(0.0, 10.0, 11)
    q = np.tile(rotations.from_euler(yaw, 0.0, 0.0), (len(t), 1))
    z = np.zeros((len(t), 3))
    return NavTrajectory(t, z, z, q, z, z, z, z, z, z, z, np.zeros(len(t)))


def _fixes(lateral: float, sd_along: float, sd_across: float, corr: float) -> MarkerFixes:
    u = np.array([math.cos(MARKER.axis), math.sin(MARKER.axis)])
    w = np.array([-u[1], u[0]])
    p = np.array([MARKER.easting, MARKER.northing]) + lateral * w
    one = np.ones(1)
    return MarkerFixes(
        time=5.0 * one,
        marker_id=np.array(["M1"]),
        position_n=p[None, :],
        axis=MARKER.axis * one,
        speed=one,
        lateral_offset=lateral * one,
        height=0.1 * one,
        sd_time=0.002 * one,
        sd_along=sd_along * one,
        sd_across=sd_across * one,
        sd_speed=0.01 * one,
        score=one,
        correlation=corr * one,
        sd_height=0.002 * one,
    )


def test_given_a_yawed_head_when_the_fix_is_moved_then_it_stays_on_the_head_x_line():
    yaw = MARKER.axis + math.pi / 2 - math.radians(22.0)  # head x 22 deg off the across axis
    fx = _fixes(lateral=0.03, sd_along=0.004, sd_across=0.02, corr=0.5)
    out = fixes_on_sweep_lines(fx, _motion(yaw), (MARKER,))
    x_n = np.array([math.cos(yaw), math.sin(yaw)])
    n_n = np.array([-x_n[1], x_n[0]])
    # THEN the moved point lies on the line through the fitted point along the head's x ...
    assert abs(n_n @ (out.position_n[0] - fx.position_n[0])) < 1e-12
    # ... and on the marker axis (across = 0), with the lateral offset consumed
    w = np.array([-math.sin(MARKER.axis), math.cos(MARKER.axis)])
    assert abs(w @ (out.position_n[0] - [MARKER.easting, MARKER.northing])) < 1e-12
    assert out.lateral_offset[0] == 0.0
    # the covariance's long axis is the head's x line and its short axis keeps the fit's sd
    c = np.array(
        [
            [out.sd_along[0] ** 2, out.correlation[0] * out.sd_along[0] * out.sd_across[0]],
            [out.correlation[0] * out.sd_along[0] * out.sd_across[0], out.sd_across[0] ** 2],
        ]
    )
    lam, vec = np.linalg.eigh(c)
    theta = yaw - MARKER.axis
    t_m = np.array([math.cos(theta), math.sin(theta)])
    assert abs(abs(vec[:, 1] @ t_m) - 1.0) < 1e-9
    assert math.sqrt(lam[1]) >= 0.03 / abs(t_m[1])  # at least the ambiguous lateral offset
    assert math.sqrt(lam[0]) < 0.02  # the precise direction stays precise


def test_given_an_unyawed_head_then_the_along_position_and_its_sd_are_unchanged():
    yaw = MARKER.axis + math.pi / 2  # head x exactly across the marker axis
    fx = _fixes(lateral=-0.02, sd_along=0.003, sd_across=0.015, corr=0.0)
    out = fixes_on_sweep_lines(fx, _motion(yaw), (MARKER,))
    assert np.allclose(out.position_n, [[MARKER.easting, MARKER.northing]], atol=1e-12)
    assert math.isclose(out.sd_along[0], 0.003, rel_tol=1e-9)
    assert math.isclose(out.sd_across[0], math.hypot(0.02, 0.015), rel_tol=1e-9)
    assert abs(out.correlation[0]) < 1e-9


def test_the_line_covariance_is_honest_for_an_ambiguous_lateral_sign():
    """Monte Carlo: the head passes at a lateral offset +l or -l (the sign the imprint cannot
    tell), the fit returns |l| with its sd and a point on the right line; the moved fixes'
    Mahalanobis distances to the truth have a mean near 2 (chi2(2)) -- honest, at worst
    cautious."""
    rng = np.random.default_rng(4)
    yaw = MARKER.axis + math.pi / 2 - math.radians(22.0)
    theta = yaw - MARKER.axis
    t_m = np.array([math.cos(theta), math.sin(theta)])
    n_m = np.array([-t_m[1], t_m[0]])
    u = np.array([math.cos(MARKER.axis), math.sin(MARKER.axis)])
    w = np.array([-u[1], u[0]])
    c = np.array([MARKER.easting, MARKER.northing])
    d2 = []
    for _ in range(400):
        l_true = rng.normal(0.0, 0.03)
        sd_n = 0.003
        l_fit = abs(l_true) + rng.normal(0, 0.005)  # the magnitude, sign unknown
        # the imprint fixes where the marker lies across the head's x line: the truth is on
        # the fitted point's line (up to the fit's noise across it), where across = l_true
        true_m = (
            np.array([0.0, l_fit]) + (l_true - l_fit) / t_m[1] * t_m + rng.normal(0, sd_n) * n_m
        )
        fx = _fixes(lateral=l_fit, sd_along=sd_n, sd_across=0.005, corr=0.0)
        out = fixes_on_sweep_lines(fx, _motion(yaw), (MARKER,))
        e = out.position_n[0] - (c + true_m[0] * u + true_m[1] * w)
        e_m = np.array([e @ u, e @ w])
        r = out.correlation[0] * out.sd_along[0] * out.sd_across[0]
        cov = np.array([[out.sd_along[0] ** 2, r], [r, out.sd_across[0] ** 2]])
        d2.append(e_m @ np.linalg.solve(cov, e_m))
    assert 0.5 < np.mean(d2) <= 2.2


def test_a_wrong_marker_identity_is_dropped_by_its_neighbours():
    """GIVEN fixes every 0.7 s along a sweep whose prior has drifted by 0.8 m but moves
    right, one of them named as the other marker (1 m away), THEN only that one is dropped."""
    from sweepmap.markers.geometry import consistent

    t = np.arange(6) * 0.7
    true_e = np.where(np.arange(6) % 2 == 0, -0.5, 0.5)  # M1, M2, M1, ...
    pos = np.column_stack([true_e, np.zeros(6)])
    pos[3, 0] = -0.5  # the pass over M2 named M1
    one = np.ones(6)
    fx = MarkerFixes(
        t, np.array(["M1", "M2", "M1", "M1", "M1", "M2"]), pos, 0 * one, one, 0 * one,
        0.1 * one, 0.002 * one, 0.002 * one, 0.03 * one, 0.01 * one, one,
    )
    tt = np.linspace(-1.0, 5.0, 601)
    prior_e = np.interp(tt, t, true_e) + 0.8 + 0.01 * tt  # drifted, but its motion is right
    z = np.zeros((len(tt), 3))
    p = z.copy()
    p[:, 0] = prior_e
    q = np.tile([1.0, 0, 0, 0], (len(tt), 1))
    motion = NavTrajectory(tt, p, z, q, z, z, z, z, z, z, z, np.zeros(len(tt)))
    keep = consistent(fx, motion)
    assert keep.tolist() == [True, True, True, False, True, True]
