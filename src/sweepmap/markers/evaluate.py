"""Monte-Carlo evaluation of the markers stage against simulated truth (acceptance figures).

This module simulates sessions (:mod:`sweepmap.sim`, imported inside the functions: the stage
itself never uses the simulator or the truth) and scores :func:`detect_markers` against
``truth/marker_passes``.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from sweepmap import rotations
from sweepmap.markers.detect import MarkerConfig, MarkerDetection, detect_markers
from sweepmap.markers.templates import LearnedTemplates, PhysicsTemplates, TemplateBank
from sweepmap.types import HeadConfig, NavTrajectory, Session

#: The thesis' identification range (section 5.1.4): vertical <= 105 mm, lateral <= 90 mm.
RANGE_HEIGHT_M = 0.105
RANGE_LATERAL_M = 0.09
#: A fix matches a truth pass within this time [s].
MATCH_S = 0.1


def score(session: Session, result: MarkerDetection) -> dict[str, Any]:
    """Match fixes to truth passes; per-pass errors and counts.

    Returns a dict with ``passes`` (in range), ``detected``, ``identified``, ``false``
    (fixes matching no pass or the wrong marker), ``duration_s`` and arrays ``along_err``
    (m), ``speed_rel_err``, ``crb_along`` (m) of the correctly identified in-range passes.
    """
    assert session.truth is not None and session.truth.marker_passes is not None
    mp = session.truth.marker_passes
    fx = result.fixes
    acc = [d for d in result.detections if d.accepted]
    in_range = (mp.height <= RANGE_HEIGHT_M) & (np.abs(mp.lateral_offset) <= RANGE_LATERAL_M)
    detected = identified = false = 0
    along, speed, crb = [], [], []
    crb_c: list[float] = []
    across: list[float] = []
    sd_al: list[float] = []
    corr: list[float] = []
    used = np.zeros(len(fx), dtype=bool)
    for k in range(len(mp.time)):
        dt = np.abs(fx.time - mp.time[k]) if len(fx) else np.zeros(0)
        j = int(np.argmin(dt)) if len(dt) else -1
        hit = j >= 0 and dt[j] < MATCH_S
        if hit:
            used[j] = True
        if not in_range[k]:
            continue
        if hit:
            detected += 1
            if fx.marker_id[j] == mp.marker_id[k]:
                identified += 1
                along.append((fx.time[j] - mp.time[k]) * mp.speed[k])
                speed.append(fx.speed[j] / mp.speed[k] - 1.0)
                det = next(d for d in acc if d.params[0] == fx.time[j])
                crb.append(det.crb_time * abs(mp.speed[k]))
                if det.motion is not None:
                    cv = det.motion.cov
                    crb_c.append(math.sqrt(max(cv[0, 0] - cv[0, 1] ** 2 / cv[1, 1], 0.0)))
                    across.append(fx.lateral_offset[j] - mp.lateral_offset[k])
                    sd_al.append(fx.sd_along[j])
                    corr.append(fx.correlation[j] if fx.correlation is not None else 0.0)
            else:
                false += 1
    false += int(np.sum(~used))
    duration = (
        float(session.detector.time[-1] - session.detector.time[0]) if session.detector else 0.0
    )
    return {
        "passes": int(in_range.sum()),
        "detected": detected,
        "identified": identified,
        "false": false,
        "duration_s": duration,
        "along_err": np.array(along),
        "speed_rel_err": np.array(speed),
        "crb_along": np.array(crb),
        "crb_along_cond": np.array(crb_c),
        "across_err": np.array(across),
        "sd_along": np.array(sd_al),
        "correlation": np.array(corr),
    }


def _summary(rows: list[dict[str, Any]], seconds: float) -> dict[str, Any]:
    passes = sum(r["passes"] for r in rows)
    along = np.concatenate([r["along_err"] for r in rows]) if rows else np.zeros(0)
    speed = np.concatenate([r["speed_rel_err"] for r in rows]) if rows else np.zeros(0)
    crb = np.concatenate([r["crb_along"] for r in rows]) if rows else np.zeros(0)
    dur = sum(r["duration_s"] for r in rows)

    def cat(key: str) -> Any:
        return np.concatenate([r[key] for r in rows if key in r]) if rows else np.zeros(0)

    crb_c, across, sd_al, corr = (
        cat("crb_along_cond"),
        cat("across_err"),
        cat("sd_along"),
        cat("correlation"),
    )
    extra: dict[str, float] = {}
    if crb_c.size:
        extra["crb_along_conditional_m"] = float(np.sqrt(np.mean(crb_c**2)))
    if across.size == along.size and across.size > 2:
        # fix errors (true - fix) flip both signs: the correlation is that of (along, across)
        extra["correlation_predicted_mean"] = float(np.mean(corr))
        extra["correlation_empirical"] = float(np.corrcoef(along, across)[0, 1])
        extra["along_err_over_sd_rms"] = float(np.sqrt(np.mean((along / sd_al) ** 2)))
    rmse = float(np.sqrt(np.mean(along**2))) if along.size else float("nan")
    crb_rms = float(np.sqrt(np.mean(crb**2))) if crb.size else float("nan")
    return {
        "passes": passes,
        "recall": sum(r["detected"] for r in rows) / max(passes, 1),
        "identification": sum(r["identified"] for r in rows) / max(passes, 1),
        "false_per_10min": sum(r["false"] for r in rows) / max(dur, 1e-9) * 600.0,
        "along_rmse_m": rmse,
        "along_bias_m": float(np.mean(along)) if along.size else float("nan"),
        "crb_along_m": crb_rms,
        "rmse_over_crb": rmse / crb_rms if crb.size else float("nan"),
        "speed_rms_rel": float(np.sqrt(np.mean(speed**2))) if speed.size else float("nan"),
        "detect_seconds_per_10min": seconds / max(dur, 1e-9) * 600.0,
        **extra,
    }


def benchmark_markers(
    seeds: list[int],
    *,
    duration_s: float = 600.0,
    preset: str = "pinpoint",
    head_diameter_m: float | None = None,
    config: MarkerConfig | None = None,
    prior: str | None = None,
    learned: bool = False,
) -> dict[str, Any]:
    """Simulate, detect and score; the acceptance figures of docs/markers.md.

    Parameters
    ----------
    seeds : list of int -- one simulated session each.
    duration_s : float, s
    preset : str -- scenario preset.
    head_diameter_m : float, optional
        Simulate with a head of this diameter while the session's ``[head]`` claims the
        nominal one; then both physics (nominal) and learned (from the reference passes)
        templates are scored.
    config : MarkerConfig, optional
    prior : None, "truth-noisy" or "navigation"
        Motion prior of the detection: none (the no-motion path), :func:`truth_noisy_prior`
        (truth with unaided-navigation errors) or the unaided navigation
        (``sweepmap.navigation.navigate`` with a calibration from the calibration preset;
        its smoothed trajectory). ``prior_drift`` of each session is reported.
    learned : bool
        Also score templates learned from the session's reference passes on the nominal head
        (always scored with ``head_diameter_m``). They are what ``sweepmap process`` uses when
        every marker has a reference pass; unlike the physics templates they hold the
        detector's time-stamp latency, which session.toml does not state.

    Returns
    -------
    dict
        ``physics`` (and ``learned`` when ``head_diameter_m`` is given): recall,
        identification, false_per_10min, along_rmse_m, crb_along_m, rmse_over_crb,
        speed_rms_rel, detect_seconds_per_10min (the timed calls only: the first session is
        detected once untimed before, so that numba's compilation is not counted); and
        ``seeds``, ``duration_s``.
    """
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    base = load_scenario(preset)
    nominal = base.head
    out: dict[str, Any] = {"seeds": list(seeds), "duration_s": duration_s}
    rows: dict[str, list[dict[str, Any]]] = {"physics": [], "learned": []}
    secs = {"physics": 0.0, "learned": 0.0}
    phys_bank: TemplateBank | None = None
    for seed in seeds:
        sc = replace(base, seed=int(seed), duration_s=float(duration_s))
        if head_diameter_m is not None:
            sc = replace(sc, head=replace(nominal, diameter_m=float(head_diameter_m)))
        session = simulate(sc)
        if head_diameter_m is not None:  # the session claims the nominal head
            session = replace(session, config=replace(session.config, head=nominal))
        if phys_bank is None:
            phys_bank = PhysicsTemplates().fit(session.config.head, session.markers).bank_
        banks = {"physics": phys_bank}
        if head_diameter_m is not None or learned:
            banks["learned"] = (
                LearnedTemplates().fit(session.references, session.markers, nominal).bank_
            )
        motion = None
        if prior == "truth-noisy":
            motion = truth_noisy_prior(session, int(seed))
        elif prior == "navigation":
            motion = _navigation_prior(session)
        elif prior is not None:
            raise ValueError(f"unknown prior {prior!r}")
        if motion is not None:
            out.setdefault("prior_drift", []).append(prior_drift(session, motion))
        for name, bank in banks.items():
            if seed == seeds[0]:
                # untimed warm-up: the first call compiles the numba kernels (tens of seconds
                # with a cold cache), which is not the detection's cost per session
                detect_markers(session, templates=bank, config=config, motion=motion)
            t0 = time.perf_counter()
            res = detect_markers(session, templates=bank, config=config, motion=motion)
            secs[name] += time.perf_counter() - t0
            rows[name].append(score(session, res))
            if name == "learned":
                out["learned_diameter_m"] = bank.info.get("diameter_m")
                out.setdefault("learned_latency_s", []).append(bank.latency_s)
        out.setdefault("simulated_latency_s", []).append(sc.detector.latency_s)
    for name, r in rows.items():
        if r:
            out[name] = _summary(r, secs[name])
    return out


def truth_noisy_prior(
    session: Session,
    seed: int = 0,
    *,
    drift_m_per_min: float = 0.3,
    velocity_sd_m_s: float = 0.03,
    attitude_sd_deg_per_min: float = 0.5,
    height_sd_m: float = 0.005,
    height_corr_s: float = 1.0,
) -> NavTrajectory:
    """A test motion prior built from truth with realistic unaided-navigation errors
    (benchmark and tests only -- it reads the truth):

    * a velocity error, independent N(0, ``velocity_sd_m_s``) per east/north at every whole
      second and linear in between (continuous), integrated into the position;
    * plus a smooth position random walk (1 s knots, cubic spline) of ``drift_m_per_min`` sd
      per axis after one minute;
    * an attitude random walk of ``attitude_sd_deg_per_min`` per axis after one minute;
    * the upward coordinate from truth plus a correlated (``height_corr_s``) error of
      ``height_sd_m`` (the range sensors).
    """
    assert session.truth is not None and session.imu is not None
    rng = np.random.default_rng(int(seed) + 9173)
    tr = session.truth.trajectory
    t = np.asarray(session.imu.time, float)
    pos = np.column_stack([np.interp(t, tr.time, tr.position_n[:, k]) for k in range(3)])
    vel = np.gradient(pos, t, axis=0)
    q_true = np.column_stack([np.interp(t, tr.time, tr.quat_nb[:, k]) for k in range(4)])
    q_true /= np.linalg.norm(q_true, axis=1, keepdims=True)
    n = len(t)
    dt = float(np.median(np.diff(t)))
    knots = np.arange(math.floor(t[0]), math.ceil(t[-1]) + 2.0)
    dv = np.zeros((n, 3))
    for k in range(2):
        dv[:, k] = np.interp(t, knots, rng.normal(0.0, velocity_sd_m_s, len(knots)))
    dp = np.cumsum(dv, axis=0) * dt
    # a smooth random walk (cubic spline through 1 s knots): the relative motion over the
    # ~0.3 s imprint window stays good to about a millimetre once a constant velocity is free
    from scipy.interpolate import CubicSpline

    walk = np.cumsum(rng.normal(0.0, drift_m_per_min / math.sqrt(60.0), (len(knots), 2)), axis=0)
    dp[:, :2] += CubicSpline(knots, walk, axis=0)(t)
    a = math.exp(-dt / height_corr_s)
    e = rng.normal(0.0, height_sd_m * math.sqrt(1 - a * a), n)
    hz = np.zeros(n)
    hz[0] = rng.normal(0.0, height_sd_m)
    for i in range(1, n):
        hz[i] = a * hz[i - 1] + e[i]
    dp[:, 2] = hz
    att_walk = math.radians(attitude_sd_deg_per_min) / math.sqrt(60.0 / dt)
    rv = np.cumsum(rng.normal(0.0, att_walk, (n, 3)), axis=0)
    q = rotations.quat_multiply(rotations.from_rotvec(rv), q_true)
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    z3 = np.zeros((n, 3))
    return NavTrajectory(
        time=t,
        position_n=pos + dp,
        velocity_n=vel + dv,
        quat_nb=q,
        position_sd_n=np.full((n, 3), drift_m_per_min),
        velocity_sd_n=np.full((n, 3), velocity_sd_m_s),
        attitude_sd_n=np.full((n, 3), math.radians(attitude_sd_deg_per_min)),
        acc_bias_b=z3,
        gyro_bias_b=z3,
        acc_bias_sd_b=z3,
        gyro_bias_sd_b=z3,
        ground_offset=np.zeros(n),
    )


def prior_drift(session: Session, prior: NavTrajectory) -> dict[str, float]:
    """Horizontal error of a prior against truth: RMS, max and the max change over 60 s [m]."""
    assert session.truth is not None
    tr = session.truth.trajectory
    p = np.column_stack([np.interp(prior.time, tr.time, tr.position_n[:, k]) for k in range(3)])
    e = prior.position_n[:, :2] - p[:, :2]
    h = np.linalg.norm(e, axis=1)
    dt = float(np.median(np.diff(prior.time)))
    k = max(1, round(60.0 / dt))
    ch = np.linalg.norm(e[k:] - e[:-k], axis=1) if len(e) > k else h - h[0]
    return {
        "rms_m": float(np.sqrt(np.mean(h**2))),
        "max_m": float(h.max()),
        "max_change_60s_m": float(ch.max()) if ch.size else 0.0,
        "height_rms_m": float(np.sqrt(np.mean((prior.position_n[:, 2] - p[:, 2]) ** 2))),
    }


def _navigation_prior(session: Session) -> NavTrajectory:
    """The unaided navigation of ``session`` (smoothed), with a calibration session's result."""
    from sweepmap.calibration.run import calibrate_session
    from sweepmap.navigation import navigate  # benchmark only: the stage never imports it
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    cal = calibrate_session(simulate(load_scenario("calibration"))).calibration
    nav = navigate(session, None, calibration=cal)
    out = nav.smoothed if getattr(nav, "smoothed", None) is not None else nav.filtered
    assert out is not None
    return out


def nominal_head() -> HeadConfig:
    """The nominal ATMID head (``HeadConfig()``)."""
    return HeadConfig()
