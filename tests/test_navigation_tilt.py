"""Re-alignment after a long IMU gap (``navigation.aiding.tilt``): identities and accuracy."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from sweepmap import rotations
from sweepmap.navigation import NavigationConfig
from sweepmap.navigation.aiding.tilt import tilt_model, triad, up_between_turns
from sweepmap.navigation.config import GAP_TILT
from sweepmap.navigation.run import prepare

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "navigation_bench.py"
_spec = importlib.util.spec_from_file_location("navigation_bench", _BENCH)
assert _spec is not None and _spec.loader is not None
nb = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("navigation_bench", nb)
_spec.loader.exec_module(nb)

FIELD_N = np.array([0.0, 20.6, -44.4])  # uT, about Prague's (inclination 65 deg)


def _innovations(q_meas: np.ndarray, r_hat: np.ndarray, full: bool) -> np.ndarray:
    out = []
    for c in range(3 if full else 2):
        par = np.zeros(8)
        par[:4], par[4], par[5] = q_meas, c, 1.0 if full else 0.0
        h = np.zeros(16)
        out.append(tilt_model(np.zeros(17), r_hat, par, h))
        assert h[6 + c] == 1.0 and np.count_nonzero(h) == 1
    return np.array(out)


@pytest.mark.parametrize("seed", range(5))
def test_triad_and_the_innovation_are_exact_rotations(seed: int) -> None:
    """GIVEN a true attitude and an estimate up to 1 rad away, THEN TRIAD of the true up and
    field recovers the attitude, the full innovation is the rotation vector phi with
    R_true = exp([phi]x) R_hat, and the tilt-only innovation's rotation brings the estimated
    up onto the vertical exactly (it is not a small-angle form)."""
    rng = np.random.default_rng(seed)
    q_true = rotations.from_euler(*rng.uniform([-np.pi, -0.3, -0.3], [np.pi, 0.3, 0.3]))
    r_true = rotations.as_matrix(q_true)
    u_b, m_b = r_true.T @ np.array([0.0, 0.0, 1.0]), r_true.T @ FIELD_N
    r_meas = triad(u_b, m_b, FIELD_N)
    np.testing.assert_allclose(r_meas, r_true, atol=1e-12)
    r_hat = rotations.as_matrix(rotations.from_rotvec(rng.uniform(-0.6, 0.6, 3))) @ r_true
    q_meas = rotations.from_matrix(r_meas)
    phi = _innovations(q_meas, r_hat, full=True)
    np.testing.assert_allclose(
        rotations.as_matrix(rotations.from_rotvec(phi)) @ r_hat, r_true, atol=1e-9
    )
    tilt = _innovations(q_meas, r_hat, full=False)
    fixed = rotations.as_matrix(rotations.from_rotvec([*tilt, 0.0])) @ r_hat
    np.testing.assert_allclose(fixed @ u_b, [0.0, 0.0, 1.0], atol=1e-9)


def test_up_between_turns_matches_the_truth() -> None:
    """GIVEN simulated pinpoint sweeps (calibrated ADIS16405), WHEN the specific force is
    integrated between each pair of detected turns and carried back 0.2 s with the gyro,
    THEN the up direction is within 1 degree rms of the truth's (0.64 deg measured), inside
    the sigma the rows are given (``realign_tilt_sd`` per component)."""
    cal = nb.device_calibration()
    cfg = NavigationConfig()
    errs = []
    for seed in (1, 2):
        s = nb.survey("pinpoint", seed, duration_s=40.0)
        prep = prepare(s, None, cal, cfg)
        t, tt = prep.time, s.truth.trajectory
        for a, b in zip(prep.turns[:-1], prep.turns[1:], strict=True):
            k1, k2 = (int(i) for i in np.searchsorted(t, [a, b]))
            k0 = max(0, k1 - 20)
            u = up_between_turns(t, prep.gyro_b, prep.acc_b, k0, k1, k2)
            y = rotations.as_matrix(tt.quat_nb[np.searchsorted(tt.time, t[k0])]) @ u
            errs.append(np.arctan2(np.hypot(y[0], y[1]), y[2]))
    e = np.asarray(errs)
    assert e.size > 40
    rms = float(np.sqrt(np.mean(e**2)))
    assert rms < np.radians(1.0)
    # two components of sd realign_tilt_sd: the 2-D tilt rms is sqrt(2) sd at most
    assert rms < np.sqrt(2.0) * cfg.realign_tilt_sd


@pytest.mark.parametrize("seed", (5, 6, 7))
def test_deferred_heading_when_the_compass_is_off_at_the_start(seed: int) -> None:
    """GIVEN a magnetometer that reads nothing for the first 20 s (the static start
    included), THEN the initial heading comes from the first half sweep it reads, carried
    back with the gyro: within 3 sigma of the truth, and the sigma a few degrees (it was
    +-pi, from which the error-state filter converged to a wrong heading)."""
    import dataclasses

    from sweepmap.sim.faults import FaultSpec
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    sc = load_scenario("pinpoint", seed=seed, duration_s=40.0)
    sc = dataclasses.replace(
        sc,
        reference_passes=(),
        detector=dataclasses.replace(sc.detector, enabled=False),
        faults=(FaultSpec("magnetometer", "off", 0.0, 20.0),),
    )
    s = simulate(sc)
    assert s.truth is not None
    prep = prepare(s, None, nb.device_calibration(), NavigationConfig())
    tt = s.truth.trajectory
    yaw0 = rotations.to_euler(prep.x0[6:10])[0]
    yaw_true = rotations.to_euler(tt.quat_nb[int(np.searchsorted(tt.time, prep.time[0]))])[0]
    err = float(np.angle(np.exp(1j * (yaw0 - yaw_true))))
    sd = float(np.sqrt(prep.p0[8, 8]))
    assert sd < np.radians(5.0)
    assert abs(err) < 3.0 * sd


def test_no_rows_without_a_long_gap() -> None:
    """A session without an IMU gap longer than ``realign_gap_s`` has no re-alignment rows
    (the fault-free navigation is unchanged by the source)."""
    s = nb.survey("pinpoint", 1, duration_s=20.0)
    prep = prepare(s, None, None, NavigationConfig())
    assert not np.any(prep.rows.source == GAP_TILT)
