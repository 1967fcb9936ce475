"""Markers stage with a motion prior (map matching): statistics, identification, rejection."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from sweepmap.markers import LearnedTemplates, MarkerConfig, PhysicsTemplates, detect_markers
from sweepmap.markers.evaluate import (
    RANGE_HEIGHT_M,
    RANGE_LATERAL_M,
    _navigation_prior,
    truth_noisy_prior,
)
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.types import Session


@pytest.fixture(scope="module")
def pinpoint_40s() -> Session:
    return simulate(replace(load_scenario("pinpoint"), seed=11, duration_s=40.0))


def _one_node_bank(session: Session):  # type: ignore[no-untyped-def]
    """Templates learned from the session's reference passes at one node (100 mm, 30 mm, 0)."""
    return (
        LearnedTemplates(heights=(0.1,), laterals=(0.03,), tilts=(0.0,))
        .fit(session.references, session.markers, session.config.head)
        .bank_
    )


@pytest.fixture(scope="module")
def learned_bank(pinpoint_40s: Session):  # type: ignore[no-untyped-def]
    return _one_node_bank(pinpoint_40s)


@pytest.fixture(scope="module")
def motion_result(pinpoint_40s: Session, learned_bank):  # type: ignore[no-untyped-def]
    prior = truth_noisy_prior(pinpoint_40s, 11)
    return detect_markers(pinpoint_40s, templates=learned_bank, motion=prior)


def _matched(session: Session, res):  # type: ignore[no-untyped-def]
    mp = session.truth.marker_passes  # type: ignore[union-attr]
    fx = res.fixes
    rows = []
    for k in range(len(mp.time)):
        if mp.height[k] > RANGE_HEIGHT_M or abs(mp.lateral_offset[k]) > RANGE_LATERAL_M:
            continue
        if not len(fx):
            rows.append((k, -1))
            continue
        j = int(np.argmin(np.abs(fx.time - mp.time[k])))
        rows.append((k, j if abs(fx.time[j] - mp.time[k]) < 0.1 else -1))
    return mp, fx, rows


@pytest.mark.xfail(
    reason="known (docs/markers.md): 2 of 8 fixes on this session are 4 sd off -- the (l, yaw)/"
    "(-l, -yaw) mirror and the prior's height/velocity errors are not yet in the sd",
    strict=False,
)
def test_motion_fixes_are_identified_and_their_sd_is_honest(
    pinpoint_40s: Session,
    motion_result,  # type: ignore[no-untyped-def]
) -> None:
    # GIVEN a 40 s pinpoint session and a truth-noisy unaided prior (drift ~0.3 m/min)
    # WHEN markers are detected with the motion model
    mp, fx, rows = _matched(pinpoint_40s, motion_result)
    hits = [(k, j) for k, j in rows if j >= 0]
    # THEN most in-range passes give a fix, every one of them names the right marker
    assert len(hits) >= 0.8 * len(rows)
    assert all(fx.marker_id[j] == mp.marker_id[k] for k, j in hits)
    # AND the along-track error over the fix's sd has a spread within [0.6, 1.6]
    z = np.array([(fx.time[j] - mp.time[k]) * mp.speed[k] / fx.sd_along[j] for k, j in hits])
    assert 0.6 <= float(np.std(z)) <= 1.6
    # AND the speed is within 10 % on every fix (the prior's velocity plus the fitted dv)
    speed = np.array([fx.speed[j] / mp.speed[k] - 1.0 for k, j in hits])
    assert np.all(np.abs(speed) < 0.10)


def test_identification_margin_to_the_other_marker(motion_result) -> None:  # type: ignore[no-untyped-def]
    # GIVEN accepted motion fits WHEN the two markers' hypotheses are compared
    acc = [d for d in motion_result.detections if d.accepted]
    # THEN the runner-up is always the other marker and clearly worse
    assert acc
    assert all(d.runner_up and d.runner_up != d.marker_id for d in acc)
    assert min(d.margin for d in acc) >= MarkerConfig().motion_min_margin


def test_a_target_only_window_is_rejected(pinpoint_40s: Session, learned_bank) -> None:  # type: ignore[no-untyped-def]
    # GIVEN a pinpoint session simulated without the markers (only the targets T1-T3, the
    # soil and noise under the head) while markers.toml still lists M1 and M2
    sc = load_scenario("pinpoint")
    sc = replace(sc, seed=11, duration_s=20.0, markers=(), reference_passes=())
    ses = simulate(sc)
    ses = replace(ses, markers=pinpoint_40s.markers)
    prior = truth_noisy_prior(ses, 11)
    # WHEN detected with the motion model
    res = detect_markers(ses, templates=learned_bank, motion=prior)
    # THEN no fix: targets, soil and noise fit no marker template within the noise
    assert len(res.fixes) == 0


def test_identification_ignores_the_priors_absolute_position(
    pinpoint_40s: Session,
    learned_bank: Any,
    motion_result: Any,
) -> None:
    # GIVEN the truth-noisy prior shifted by 5 m east and 3 m north (an unaided prior drifts
    # by metres over minutes; nothing gates on its absolute position)
    prior = truth_noisy_prior(pinpoint_40s, 11)
    shifted = replace(prior, position_n=prior.position_n + np.array([5.0, 3.0, 0.0]))
    # WHEN detected with the shifted prior
    res = detect_markers(pinpoint_40s, templates=learned_bank, motion=shifted)
    # THEN the same passes are found and named alike (identification by the template fit)
    a, b = motion_result.fixes, res.fixes
    assert len(b) == len(a) > 0
    assert np.array_equal(a.marker_id, b.marker_id)
    assert np.allclose(a.time, b.time, atol=2e-3)


def _refinement_gains(inputs: tuple[Any, ...], out: tuple[Any, ...]) -> np.ndarray:
    """For every fit of a batch that ended with a parameter at a bound: how much scipy's
    bounded least squares (trf) lowers its cost [sigma^2] when started from it."""
    from scipy.optimize import least_squares

    from sweepmap.markers import kernel

    (win_ptr, tau, z, rot, pos0, _act, disc_ptr, offsets, ca, cd, origin, step, prod, scale,
     order, sigma, theta0, pmean, pw_all, lo, hi, _it) = inputs
    theta = out[0]
    gains = []
    for w in range(len(win_ptr) - 1):
        a, e = int(win_ptr[w]), int(win_ptr[w + 1])
        n = e - a
        pw = pw_all[w]  # the priors' weights of this window
        q = np.empty((n, order + 1))
        kernel._baseline_basis_into(tau[a:e], order, q)
        for j in range(pos0.shape[0]):
            d0, d1 = int(disc_ptr[j]), int(disc_ptr[j + 1])
            p0 = np.ascontiguousarray(pos0[j, a:e])
            for s in range(theta0.shape[2]):
                th, lo_, hi_ = theta[w, j, s], lo[w, j, s], hi[w, j, s]
                if not np.all(np.isfinite(th)) or not np.any((th <= lo_) | (th >= hi_)):
                    continue
                bufs = (np.empty((n, 3)), np.empty(n, complex), np.empty((n, 3), complex),
                        np.empty(n, complex))
                cols = np.empty((n, 7), complex)
                args = (tau[a:e], z[a:e], p0, rot[a:e], offsets[d0:d1], ca[d0:d1], cd[d0:d1],
                        origin, step, prod, scale, q, sigma, pmean, pw)

                def res(x: np.ndarray, args: Any = args, bufs: Any = bufs,
                        pw: Any = pw) -> np.ndarray:
                    kernel._model_and_cost(x, *args, *bufs)
                    return np.concatenate([bufs[3].real, bufs[3].imag, pw * (x - pmean)])

                def jac(x: np.ndarray, args: Any = args, bufs: Any = bufs,
                        cols: Any = cols, q: Any = q, pw: Any = pw) -> np.ndarray:
                    kernel._model_and_cost(x, *args, *bufs)
                    kernel._jacobian(x, args[0], bufs[1], bufs[2], q, sigma, cols)
                    return np.vstack([cols.real, cols.imag, np.diag(pw)])

                c0 = float(np.sum(res(th) ** 2))
                fit = least_squares(res, th, jac=jac, bounds=(lo_, hi_), method="trf",
                                    x_scale="jac")
                gains.append(c0 - 2.0 * fit.cost)
    return np.asarray(gains)


def test_a_fit_held_at_a_bound_is_converged_as_bounded_least_squares_finds_it(
    pinpoint_40s: Session, learned_bank: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The motion fit's active set (kernel._lm): a parameter at a bound whose gradient points
    out of the box is held. Clipping the whole step instead had left the fits at a bound
    creeping along it until max_iter: started from their solutions, scipy's bounded least
    squares then still gained a median ~1 sigma^2, and over 1 sigma^2 on about half of them
    (pinpoint seed 1, 120 s; docs/markers.md)."""
    from sweepmap.markers import kernel

    # GIVEN every motion fit of a session with its inputs (a wrapper on the batch)
    seen: list[tuple[Any, Any]] = []
    batch = kernel.motion_fit_batch

    def spy(inputs: Any) -> Any:
        out = batch(inputs)
        seen.append((inputs, out))
        return out

    monkeypatch.setattr(kernel, "motion_fit_batch", spy)
    detect_markers(pinpoint_40s, templates=learned_bank, motion=truth_noisy_prior(pinpoint_40s, 11))
    # WHEN scipy's bounded least squares restarts from each fit that ended at a bound
    gains = np.concatenate([_refinement_gains(i, o) for i, o in seen])
    # THEN there are such fits (wrong hypotheses, target windows), and nearly all of them are
    # already at their constrained minimum: the trilinear grid's kinks leave ~1e-3 sigma^2
    assert gains.size >= 20
    assert float(np.median(gains)) < 0.05
    assert float(np.mean(gains > 1.0)) < 0.2


def test_range_height_follows_the_coil_height(pinpoint_40s: Session) -> None:
    # GIVEN a prior whose upward coordinate is 0.1 m off (the unaided navigation's height)
    from sweepmap.markers.motion import range_height

    prior = truth_noisy_prior(pinpoint_40s, 11)
    prior = replace(prior, position_n=prior.position_n + np.array([0.0, 0.0, 0.1]))
    # WHEN the coil height is taken from the range sensors with the prior's attitude
    assert pinpoint_40s.detector is not None and pinpoint_40s.truth is not None
    t = np.asarray(pinpoint_40s.detector.time)
    h = range_height(pinpoint_40s, prior, t)
    tr = pinpoint_40s.truth.trajectory
    err = h - np.interp(t, tr.time, tr.position_n[:, 2])
    # THEN it is within millimetres of the truth (ranges: noise, roughness, vegetation)
    assert float(np.sqrt(np.mean(err[100:-100] ** 2))) < 0.006


def test_fix_correlation_is_reported_and_geometry_limits_the_along_error(
    motion_result: Any,
) -> None:
    # GIVEN motion fixes of a yawed double-D head (the operator 1.2 m behind the line)
    fx = motion_result.fixes
    acc = [d for d in motion_result.detections if d.accepted]
    # THEN every fix carries an along/across correlation coefficient inside (-1, 1)
    assert fx.correlation is not None and fx.correlation.shape == fx.time.shape
    assert np.all(np.abs(fx.correlation) < 1.0)
    # AND the fit's along sd conditional on a known lateral offset is well below the marginal
    # one on most fixes (the along error is limited by the lateral/yaw geometry)
    ratio = [
        np.sqrt(d.motion.cov[0, 0] - d.motion.cov[0, 1] ** 2 / d.motion.cov[1, 1])
        / np.sqrt(d.motion.cov[0, 0])
        for d in acc
    ]
    assert np.median(ratio) < 0.8


def _near_turn(session: Session, k: int, reach_m: float = 0.2) -> bool:
    """Whether the head turned within ``reach_m`` (along the marker's axis) of marker pass
    ``k``, before the imprint had left the pass (truth)."""
    mp, tr = session.truth.marker_passes, session.truth.trajectory  # type: ignore[union-attr]
    mk = {m.id: m for m in session.markers}[str(mp.marker_id[k])]
    u = np.array([np.cos(mk.axis), np.sin(mk.axis)])
    a = (tr.position_n[:, :2] - np.array([mk.easting, mk.northing])) @ u
    near = np.abs(tr.time - mp.time[k]) <= 1.0
    v = np.gradient(a, tr.time)
    turns = near & (np.sign(v) != np.sign(np.roll(v, 1)))
    return bool(np.any(np.abs(a[turns]) <= reach_m))


def test_a_marker_passed_just_before_a_turn_is_found() -> None:
    # GIVEN a pinpoint session (seed 8, 40 s) and its in-range passes after which the head
    # turned within 0.2 m of the marker (the pass holds only part of the imprint)
    ses = simulate(replace(load_scenario("pinpoint"), seed=8, duration_s=40.0))
    bank = _one_node_bank(ses)
    prior = truth_noisy_prior(ses, 8)
    # WHEN detected with the pass's matched filter padded past its ends (the default) and not
    padded = detect_markers(ses, templates=bank, motion=prior)
    unpadded = detect_markers(
        ses, templates=bank, motion=prior, config=MarkerConfig(segment_pad_m=0.0)
    )
    mp, fx, rows = _matched(ses, padded)
    _, _, rows0 = _matched(ses, unpadded)
    edge = [k for k, _ in rows if _near_turn(ses, k)]
    assert len(edge) >= 5
    hit, hit0 = dict(rows), dict(rows0)
    found = sum(hit[k] >= 0 for k in edge)
    found0 = sum(hit0[k] >= 0 for k in edge)
    # THEN the padded filter finds more of them, and nearly all (measured: 13 of 13 against 9)
    assert found > found0
    assert found >= 0.9 * len(edge)
    # AND they name the right marker, and no pass found without padding is lost with it
    assert all(fx.marker_id[hit[k]] == mp.marker_id[k] for k in edge if hit[k] >= 0)
    assert all(hit[k] >= 0 for k, j in rows0 if j >= 0)


def test_the_transit_speed_sd_covers_its_error() -> None:
    # GIVEN two 120 s pinpoint sessions (seeds 8 and 11), physics templates and the
    # pipeline's unaided navigation as the prior
    z = []
    for seed in (8, 11):
        ses = simulate(replace(load_scenario("pinpoint"), seed=seed, duration_s=120.0))
        bank = PhysicsTemplates().fit(ses.config.head, ses.markers).bank_
        res = detect_markers(ses, templates=bank, motion=_navigation_prior(ses))
        mp, fx, rows = _matched(ses, res)
        z += [(abs(fx.speed[j]) - abs(mp.speed[k])) / fx.sd_speed[j] for k, j in rows if j >= 0]
    # WHEN the speed errors are scaled by their sd
    rms = float(np.sqrt(np.mean(np.square(z))))
    # THEN they spread like a unit normal: measured 0.77 with the 3 % floor of the fit's sd,
    # 1.35 without it (0.97 and 2.04 on 10 sessions, docs/markers.md)
    assert len(z) >= 100
    assert 0.6 <= rms <= 1.25, rms


def _det(t: float, mid: str, chi2: float, speed: float = 0.5) -> Any:
    """The fields of a Detection that the duplicate rule reads."""
    from types import SimpleNamespace

    return SimpleNamespace(params=np.array([t, speed]), marker_id=mid, chi2=chi2)


def test_duplicates_and_overlapping_identities_keep_the_best_fit() -> None:
    from sweepmap.markers.motion import _dedupe

    # GIVEN two fits of one pass as the same marker 0.1 m apart (0.2 s at 0.5 m/s)
    a, b = _det(1.0, "M1", 0.8), _det(1.2, "M1", 0.6)
    # THEN the better one stays, alone
    assert _dedupe([a, b], 0.15) == [b]
    # GIVEN two identified fits of different markers whose windows share samples
    c, d = _det(3.0, "M1", 1.9), _det(3.3, "M2", 0.7)  # 0.15 m apart
    # THEN only the better fitting identity gives a fix (with overlap_m 0.36 m), while
    # without the overlap rule both pass (they are more than min_separation apart)
    assert _dedupe([c, d], 0.15, (), 0.36) == [d]
    assert _dedupe([c, d], 0.15) == [c, d]
    # GIVEN an identified fit and a better fitting but unidentified one of another marker in
    # the same samples THEN neither gives a fix
    e, f = _det(5.0, "M1", 2.6), _det(5.3, "M2", 0.5)
    assert _dedupe([e], 0.15, [f], 0.36) == []
    # GIVEN the unidentified better fit names the same marker THEN the fix stays: it only
    # confirms the identity
    g = _det(5.1, "M1", 0.5)
    assert _dedupe([e], 0.15, [g], 0.36) == [e]
    # GIVEN imprints of two markers 0.5 m apart on one pass THEN both stay
    h, k = _det(7.0, "M1", 0.9), _det(8.0, "M2", 0.8)
    assert _dedupe([h, k], 0.15, (), 0.36) == [h, k]
