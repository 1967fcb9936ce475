"""The detector's time-stamp latency estimated from the marker fixes (markers/latency.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sweepmap.markers import MarkerConfig, PhysicsTemplates, detect_markers
from sweepmap.markers.latency import residual_latency
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.sim.truth import truth_navigation


def _sweeps(rng: np.random.Generator, n: int, tau: float, *, alternate: bool = True):  # type: ignore[no-untyped-def]
    """Fixes of a pinpoint-like survey: a pass every ~1.5 s, the direction alternating, speed
    0.4-1 m/s, a prior drifting smoothly by decimetres, 5 mm of noise per fix; two parallel
    markers (axis 0)."""
    t = np.cumsum(rng.uniform(1.0, 2.0, n))
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) if alternate else np.ones(n)
    v = sign * rng.uniform(0.4, 1.0, n)
    drift = 0.2 * np.sin(2 * np.pi * t / 90.0) + 0.001 * t  # m, along the axis
    offset = -(v * tau + drift) + rng.normal(0.0, 0.005, n)
    return t, v, offset, np.zeros(n)


def test_a_latency_is_recovered_with_an_honest_sd() -> None:
    # GIVEN 200 simulated surveys of 100 alternating passes, latency 4 ms
    rng = np.random.default_rng(1)
    z, sds = [], []
    for _ in range(200):
        t, v, off, ax = _sweeps(rng, 100, 0.004)
        # WHEN the latency is estimated with a loose prior
        est = residual_latency(t, v, off, ax, prior_sd_s=0.02)
        z.append((est.latency_s - 0.004) / est.sd_s)
        sds.append(est.sd_s)
    # THEN it is unbiased and its sd holds the error (chi2 statistics of 200 draws)
    z_arr = np.asarray(z)
    assert abs(np.mean(z_arr)) < 3.0 / np.sqrt(len(z_arr)) * 1.5
    assert 0.8 < np.sqrt(np.mean(z_arr**2)) < 1.2
    # and 100 fixes of 5 mm at ~0.7 m/s pin it to about 5 mm / (0.7 m/s sqrt(100)) ~ 0.7 ms
    assert 0.4e-3 < np.median(sds) < 1.2e-3


def test_one_way_passes_cannot_tell_a_latency_from_the_drift() -> None:
    # GIVEN passes all in one direction: v tau is a constant offset like the prior's drift
    rng = np.random.default_rng(2)
    t, v, off, ax = _sweeps(rng, 100, 0.004, alternate=False)
    v = np.full_like(v, 0.7)
    off = -(v * 0.004 + 0.1) + rng.normal(0.0, 0.005, v.size)
    # WHEN estimated with a 20 ms prior
    est = residual_latency(t, v, off, ax, prior_sd_s=0.02)
    # THEN the prior decides: no correction to speak of, and an sd near the prior's
    assert abs(est.latency_s) < 0.002
    assert est.sd_s > 0.5 * 0.02


def test_wrong_fixes_do_not_pull_the_latency() -> None:
    # GIVEN a survey where 5 of 100 fixes sit a marker separation (1 m) off
    rng = np.random.default_rng(3)
    t, v, off, ax = _sweeps(rng, 100, 0.004)
    off[[5, 17, 40, 66, 90]] += 1.0
    # WHEN estimated
    est = residual_latency(t, v, off, ax)
    # THEN they are left out and the latency is that of the others
    assert est.n_fixes == 95
    assert abs(est.latency_s - 0.004) < 3.0 * est.sd_s


def test_too_few_fixes_give_the_prior() -> None:
    est = residual_latency([1.0, 2.0], [0.5, -0.5], [0.0, 0.0], [0.0, 0.0], prior_sd_s=0.01)
    assert est.latency_s == 0.0 and est.sd_s == 0.01
    with pytest.raises(ValueError, match="one value per fix"):
        residual_latency([1.0, 2.0], [0.5], [0.0, 0.0], [0.0, 0.0])


def test_physics_template_fixes_lose_the_simulated_detector_latency() -> None:
    # GIVEN a 120 s pinpoint session (the simulator's detector stamps 4 ms late), physics
    # templates (which know no latency) and the true motion as the prior
    sc = replace(load_scenario("pinpoint"), seed=3, duration_s=120.0)
    ses = simulate(sc)
    assert ses.truth is not None
    bank = PhysicsTemplates().fit(ses.config.head, ses.markers).bank_
    prior = truth_navigation(ses, sc)
    mp = ses.truth.marker_passes

    def along_errors(estimate: bool) -> tuple[np.ndarray, np.ndarray, object]:
        res = detect_markers(
            ses, templates=bank, motion=prior, config=MarkerConfig(estimate_latency=estimate)
        )
        fx = res.fixes
        err, speed = [], []
        for k in range(len(mp.time)):
            j = int(np.argmin(np.abs(fx.time - mp.time[k])))
            if abs(fx.time[j] - mp.time[k]) < 0.1:
                err.append((fx.time[j] - mp.time[k]) * mp.speed[k])
                speed.append(mp.speed[k])
        return np.asarray(err), np.asarray(speed), res.latency

    def time_offset(err: np.ndarray, speed: np.ndarray) -> tuple[float, float]:
        """The fixes' common time offset: a latency tau moves every fix by speed * tau along
        its track, so tau is the least-squares slope of the along errors on the speed, with
        its sd from the residual scatter."""
        tau = float(np.sum(speed * err) / np.sum(speed**2))
        resid = err - speed * tau
        return tau, float(np.sqrt(np.sum(resid**2) / (len(err) - 1) / np.sum(speed**2)))

    before, speed_before, _ = along_errors(False)
    after, speed_after, est = along_errors(True)
    # WHEN the latency is estimated from the fixes
    assert est is not None
    # THEN it is the simulated one within 3 of its sd (sd under 1.5 ms) ...
    assert abs(est.latency_s - sc.detector.latency_s) < 3.0 * est.sd_s, est
    assert est.sd_s < 1.5e-3
    assert len(after) >= 80 and len(after) == len(before)
    # ... the uncorrected transits carry the simulated latency as a time offset, and the
    # corrected ones none (measured 3.32 +- 0.60 -> -0.69 +- 0.60 ms on 125 passes, the
    # estimate 4.01 +- 0.54 ms); a 0.6 ms sd tells 4 ms from zero at 6 sigma
    tau, sd = time_offset(before, speed_before)
    assert abs(tau - sc.detector.latency_s) < 3.0 * sd and sd < 1e-3, (tau, sd)
    tau, sd = time_offset(after, speed_after)
    assert abs(tau) < 3.0 * sd and sd < 1e-3, (tau, sd)
    # ... and the along-track errors shrink by the bias removed: measured 8.07 -> 7.26 mm RMS,
    # where removing a 3.3 ms offset at these speeds takes sqrt(8.07^2 - 7.26^2) = 3.5 mm
    assert np.sqrt(np.mean(after**2)) < np.sqrt(np.mean(before**2))
