"""What the pipeline does with each injected fault (issue 10; docs/reliability.md).

Every scenario is the `pinpoint` preset (60 s, seed 5, two markers, soil, three targets) of
the calibrated ADIS16405, with one fault from :mod:`sweepmap.sim.faults`, run through the
marker stage, the navigation (filter and smoother) and the imaging stage exactly as
``sweepmap process`` runs them. The fault-free run of the same seed is the reference: its
coil-centre error stays within 3 sigma on every epoch.

Asserted for every fault: nothing crashes; every detector sample of the session is either
positioned or flagged (none dropped); flagged samples lie in a cannot-analyse area when
they have a position. Per fault, the honest-sigma check: the smoothed horizontal error is
within 3 sigma (per axis) on at least 90 % of the epochs after the static start (a
chi-square-free form of the NEES bound that does not need a 3-D covariance). Faults whose
sigma is not yet honest are marked ``xfail(strict=True)`` with the measured reason: they
are open work, listed in docs/reliability.md, and the mark fails the suite the day they
start passing.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache
from typing import NamedTuple

import numpy as np
import pytest

from sweepmap.calibration.model import Calibration
from sweepmap.calibration.run import calibrate_session
from sweepmap.imaging.quality import REASONS
from sweepmap.markers import MarkerDetection
from sweepmap.pipeline import ImagingResult, image_session, markers_and_navigation
from sweepmap.pipeline_clock import ClockCheck, check_detector_clock
from sweepmap.sim.faults import FaultSpec
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.types import (
    FLAG_NAVIGATION_GAP,
    FLAG_SATURATED,
    NavigationResult,
    Session,
)

#: one xdist worker runs every scenario once (``make test`` uses ``--dist loadgroup``)
pytestmark = pytest.mark.xdist_group("faults")

SEED = 5
DURATION_S = 60.0
#: epochs within 3 sigma (each horizontal axis) for the sigma to count as honest
WITHIN_3_SIGMA = 0.90


class Run(NamedTuple):
    session: Session  # with the detector's stamps repaired (pipeline_clock)
    detection: MarkerDetection | None
    nav: NavigationResult
    imaging: ImagingResult | None
    raw: Session  # as simulated
    clock: tuple[ClockCheck, ...]


@cache
def _calibration() -> Calibration:
    return calibrate_session(simulate(load_scenario("calibration"))).calibration


@cache
def _run(faults: tuple[FaultSpec, ...]) -> Run:
    sc = dataclasses.replace(
        load_scenario("pinpoint", seed=SEED, duration_s=DURATION_S), faults=faults
    )
    raw = simulate(sc)
    cal = _calibration()
    clock = check_detector_clock(raw, lambda s, p: markers_and_navigation(s, cal, progress=p))
    session, det, nav = clock.session, clock.detection, clock.navigation
    try:
        imaging = image_session(session, nav.best)
    except ValueError:
        imaging = None
    return Run(session, det, nav, imaging, raw, clock.checks)


def _within_3_sigma(run: Run) -> float:
    traj, truth = run.nav.best, run.session.truth
    assert truth is not None
    t = np.asarray(traj.time)
    m = t > 5.0
    p = np.column_stack(
        [np.interp(t[m], truth.trajectory.time, truth.trajectory.position_n[:, k]) for k in (0, 1)]
    )
    z = np.abs(traj.position_n[m, :2] - p) / traj.position_sd_n[m, :2]
    return float(np.mean(np.all(z <= 3.0, axis=1)))


def _common_invariants(run: Run) -> None:
    """No detector sample lost; every flagged sample with a position lies in an area."""
    det = run.session.detector
    assert det is not None and run.imaging is not None
    s = run.imaging.samples
    assert len(s.time) == len(det.time)
    np.testing.assert_array_equal(s.time, det.time)
    import shapely

    flagged = np.flatnonzero((s.flag != 0) & np.all(np.isfinite(s.position_n[:, :2]), axis=1))
    if flagged.size:
        union = shapely.union_all([a.polygon for a in run.imaging.quality.areas])
        pts = shapely.points(s.position_n[flagged, :2])
        inside = shapely.covers(union, pts) | (shapely.distance(union, pts) < 1e-3)
        assert inside.all(), f"{int((~inside).sum())} flagged samples outside every area"


def test_fault_free_reference_is_honest() -> None:
    """GIVEN the fault-free session, THEN its sigma is honest and nothing is flagged."""
    run = _run(())
    _common_invariants(run)
    assert _within_3_sigma(run) >= 0.99
    assert run.nav.imu_rejected == ()
    assert run.imaging is not None and run.imaging.quality.areas == ()


# -- faults whose outcome meets the issue ------------------------------------------------
HONEST: dict[str, tuple[FaultSpec, ...]] = {
    "imu dropout 0.5 s": (FaultSpec("accelerometer", "off", 25.0, 0.5),),
    "imu intermittent 4 s": (FaultSpec("gyroscope", "intermittent", 20.0, 4.0, period_s=0.2),),
    "imu slow 25 Hz for 10 s": (FaultSpec("accelerometer", "slow", 20.0, 10.0, factor=4),),
    "gyroscope stuck 0.3 s": (FaultSpec("gyroscope", "stuck", 25.0, 0.3),),
    "gyroscope hung 1 s": (FaultSpec("gyroscope", "stuck", 25.0, 1.0),),
    "accelerometer garbage 0.5 s": (FaultSpec("accelerometer", "garbage", 25.0, 0.5),),
    "magnetometer disturbed +30 uT": (FaultSpec("magnetometer", "wrong", 10.0, 30.0, value=30.0),),
    "magnetometer off 10-30 s": (FaultSpec("magnetometer", "off", 10.0, 20.0),),
    "no magnetometer at the start": (FaultSpec("magnetometer", "off", 0.0, 20.0),),
    "range sensors off 20 s": (FaultSpec("range", "off", 15.0, 20.0),),
    "range stuck 10 s": (FaultSpec("range", "stuck", 15.0, 10.0),),
    "range garbage 5 s": (FaultSpec("range", "garbage", 15.0, 5.0),),
    "detector saturated at 1 V": (FaultSpec("detector", "saturated", value=1.0),),
    "detector off 5 s": (FaultSpec("detector", "off", 20.0, 5.0),),
    "detector garbage 0.5 s": (FaultSpec("detector", "garbage", 30.0, 0.5),),
    "detector clock jump 0.2 s": (FaultSpec("detector", "delayed", 30.0, math.inf, delay_s=0.2),),
    "missed marker": (FaultSpec("marker", "off", marker_id="M1"),),
    "displaced marker 0.3 m": (FaultSpec("marker", "wrong", marker_id="M1", offset_m=(0.3, 0.0)),),
}
#: an undeclared FeAlFeAl 0.25 m from M2, on the sweep line: its imprint still biases M2's
#: fixes by up to 16 mm (docs/markers.md), outweighed since the near-turn passes give fixes
#: too (2026-12-15; within 3 sigma on 93-98 % of pinpoint seeds 5-8, 81 % before)
FALSE_MARKER = (FaultSpec("marker", "garbage", code="FeAlFeAl", position_m=(0.25, 0.0, 0.0)),)
HONEST["false marker 0.25 m from M2"] = FALSE_MARKER
#: a gyroscope range the sweeps' yaw rate exceeds at every mid-sweep after 40 s (1.4 rad/s),
#: or from 6 s on (1.1 rad/s: clipped runs up to 0.54 s)
GYRO_RANGE = (FaultSpec("gyroscope", "saturated", value=1.4),)
HONEST["gyroscope range 1.4 rad/s"] = GYRO_RANGE
HONEST["gyroscope range 1.1 rad/s"] = (FaultSpec("gyroscope", "saturated", value=1.1),)
#: a field 30 uT off for the whole session (a magnetised part on the head): the static start's
#: field fails the compass's magnitude test, so the heading comes from the marker stage's
#: heading search (was: a confident wrong heading, 305 mm, within 3 sigma on 15 %)
HONEST["magnetometer +30 uT throughout"] = (
    FaultSpec("magnetometer", "wrong", 0.0, math.inf, value=30.0),
)


@pytest.mark.parametrize("name", sorted(HONEST))
def test_fault_keeps_sigma_honest_and_flags_its_data(name: str) -> None:
    run = _run(HONEST[name])
    _common_invariants(run)
    frac = _within_3_sigma(run)
    assert frac >= WITHIN_3_SIGMA, f"{name}: within 3 sigma on {frac:.1%} of epochs"


def test_imu_dropout_is_a_flagged_navigation_gap() -> None:
    """GIVEN 0.5 s without IMU samples, THEN the detector samples inside are flagged as a
    navigation gap and make a cannot-analyse area, and the sigma grows across the gap."""
    run = _run(HONEST["imu dropout 0.5 s"])
    assert run.imaging is not None
    s = run.imaging.samples
    inside = (s.time > 25.05) & (s.time < 25.45)
    assert inside.any() and np.all(s.flag[inside] & FLAG_NAVIGATION_GAP)
    assert "navigation gap" in {a.reason for a in run.imaging.quality.areas}
    f = run.nav.filtered
    before = np.hypot(*f.position_sd_n[np.searchsorted(f.time, 24.9), :2])
    after = np.hypot(*f.position_sd_n[np.searchsorted(f.time, 25.6), :2])
    assert after > 2 * before


@pytest.mark.parametrize(
    ("name", "reason"),
    [("gyroscope stuck 0.3 s", "stuck"), ("accelerometer garbage 0.5 s", "garbage")],
)
def test_screen_leaves_bad_imu_samples_out(name: str, reason: str) -> None:
    fault = HONEST[name][0]
    run = _run(HONEST[name])
    hits = [(a, b) for a, b, r in run.nav.imu_rejected if r == reason]
    assert hits, run.nav.imu_rejected
    a, b = hits[0]
    assert fault.start_s - 0.05 <= a and b <= fault.start_s + fault.duration_s + 0.1
    covered = sum(b - a for a, b in hits)
    assert covered >= 0.6 * fault.duration_s


def test_gyroscope_range_clipping_is_reconstructed() -> None:
    """GIVEN a gyroscope whose range (1.4 rad/s) the sweeps exceed, THEN every clipped run is
    found and reconstructed (none is left out, so no navigation gap); the sigma's honesty is
    the parametrised test above (it was 73 % when the runs were left out and bridged as
    gaps)."""
    run = _run(GYRO_RANGE)
    assert len(run.nav.imu_repaired) >= 5
    assert {r for _, _, r in run.nav.imu_repaired} == {"clipped"}
    assert run.nav.imu_rejected == ()
    raw = run.raw.imu.gyro_i
    clipped = np.any(np.abs(raw) >= 1.4, axis=1)
    t = run.raw.imu.time
    inside = np.zeros(t.size, bool)
    for a, b, _ in run.nav.imu_repaired:
        inside |= (t >= a) & (t <= b)
    assert np.array_equal(inside & clipped, clipped)  # every clipped sample was repaired
    assert run.imaging is not None
    _common_invariants(run)
    assert "navigation gap" not in {a.reason for a in run.imaging.quality.areas}


def test_detector_saturation_is_flagged_and_is_an_area() -> None:
    """GIVEN the detector clipped at 1 V (the marker imprints reach 2 V), THEN exactly the
    clipped samples -- those that differ from the fault-free session of the same seed --
    are flagged saturated, and they make cannot-analyse areas."""
    run = _run(HONEST["detector saturated at 1 V"])
    clean = _run(()).session.detector
    assert run.imaging is not None and clean is not None
    z = run.session.detector.signal
    clipped = z != clean.signal
    sat = (run.imaging.samples.flag & FLAG_SATURATED) != 0
    assert clipped.sum() > 50
    np.testing.assert_array_equal(sat, clipped)
    assert "detector saturated" in {a.reason for a in run.imaging.quality.areas}
    assert run.imaging.quality.counts["detector saturated"] == int(sat.sum())


def test_magnetometer_disturbance_is_rejected_then_recovered() -> None:
    run = _run(HONEST["magnetometer disturbed +30 uT"])
    tel = run.nav.telemetry
    mag = tel.source == "magnetometer"
    t = tel.time[mag]
    fused = tel.fused[mag]
    inside = (t > 11.0) & (t < 39.0)
    assert inside.any() and not fused[inside].any()
    assert fused[t > 41.0].any() and fused[t < 9.0].any()


def test_missed_marker_gives_no_wrong_fused_fix() -> None:
    """GIVEN M1 declared but absent, THEN M2's fixes carry the navigation and no fix that
    comes out wrong (a pass misidentified as M1) is fused."""
    run = _run(HONEST["missed marker"])
    assert run.detection is not None
    assert int(np.sum(run.detection.fixes.marker_id == "M2")) >= 10
    _wrong_fixes_are_never_fused(run)


def _wrong_fixes_are_never_fused(run: Run, limit_m: float = 0.15) -> int:
    """Every marker fix whose position is more than ``limit_m`` from the truth (along the
    marker axis or across it) is rejected by the gate; returns how many there were."""
    assert run.detection is not None and run.session.truth is not None
    f, tt = run.detection.fixes, run.session.truth.trajectory
    tel = run.nav.telemetry
    pos = tel.source == "marker_position"
    n_wrong = 0
    for k in range(len(f.time)):
        p = np.array([np.interp(f.time[k], tt.time, tt.position_n[:, j]) for j in (0, 1)])
        if np.hypot(*(f.position_n[k, :2] - p)) <= limit_m:
            continue
        n_wrong += 1
        near = pos & (np.abs(tel.time - f.time[k]) < 0.02)
        assert not np.any(tel.fused[near]), f"a fix {f.marker_id[k]} at {f.time[k]:.2f} s fused"
    return n_wrong


def test_displaced_marker_fixes_are_never_fused() -> None:
    """GIVEN M1 lying 0.3 m east of its declaration, and the head crossing it, THEN no fix
    that comes out wrong (its passes misidentified, or placed at the declared position) is
    fused: the marker stage's checks drop it or the gate rejects it. (Until the range aiding
    stopped biasing the tilt, some such fixes reached the gate; now the marker stage's
    consistency check drops them all on this session, so this test no longer asks for one.)"""
    run = _run(HONEST["displaced marker 0.3 m"])
    truth = run.session.truth
    assert truth is not None and truth.marker_passes is not None
    crossed = truth.marker_passes.marker_id == "M1"
    near = np.abs(truth.marker_passes.lateral_offset) <= 0.09
    assert int(np.sum(crossed & near)) >= 10, "the scenario must cross the displaced marker"
    _wrong_fixes_are_never_fused(run)


def test_false_marker_is_never_fused_as_a_known_marker() -> None:
    """GIVEN an undeclared marker on the sweep line, THEN it appears in the truth, and no
    fix it causes (it is identified as a declared marker, if at all) is fused."""
    run = _run(FALSE_MARKER)
    truth = run.session.truth
    assert truth is not None and truth.marker_passes is not None
    assert np.any(truth.marker_passes.marker_id == "false1")
    _wrong_fixes_are_never_fused(run)


def test_nan_magnetometer_session_round_trips(tmp_path: object) -> None:
    """A magnetometer dropout is written as NaN and read back (docs/session-format.md)."""
    from pathlib import Path

    from sweepmap.io.session import read_session, write_session

    run = _run(HONEST["magnetometer off 10-30 s"])
    path = Path(str(tmp_path)) / "s"
    write_session(run.session, path)
    back = read_session(path)
    assert back.imu.mag_i is not None
    assert np.isnan(back.imu.mag_i).any()
    np.testing.assert_array_equal(np.isnan(back.imu.mag_i), np.isnan(run.session.imu.mag_i))


# -- faults whose sigma is not yet honest (open work; docs/reliability.md) --------------
OPEN: dict[str, tuple[tuple[FaultSpec, ...], str]] = {
    "accelerometer bias jump 0.3 m/s^2": (
        (FaultSpec("accelerometer", "wrong", 20.0, 20.0, value=0.3),),
        "a 30 mg jump is far outside the bias model: the unaided prior is wrong inside it, so "
        "the marker stage finds 1 fix in its 20 s, the turn ZUPTs stay rejected (test ratio "
        "about 3) and the filter drifts by metres; within 3 sigma on 56.5 % (seed 5)",
    ),
}


@pytest.mark.parametrize("name", sorted(OPEN))
def test_open_fault_never_crashes_and_loses_nothing(name: str) -> None:
    run = _run(OPEN[name][0])
    assert run.session.detector is not None
    if run.imaging is not None:
        _common_invariants(run)


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=OPEN[n][1])) for n in OPEN],
)
def test_open_fault_sigma_is_honest(name: str) -> None:
    frac = _within_3_sigma(_run(OPEN[name][0]))
    assert frac >= WITHIN_3_SIGMA, f"{name}: within 3 sigma on {frac:.1%} of epochs"


def test_long_gyro_gap_is_realigned() -> None:
    """GIVEN the gyroscope hung for 1 s (screened out: a 1 s IMU gap, attitude sd ~1 rad),
    THEN the navigation re-aligns the head at the gap's end from the next half sweep (tilt
    and compass heading: one gap_tilt group of three rows, fused), the attitude error right
    after it is below 3 degrees, and the trajectory does not diverge (it did, by 1.3 km);
    the unaided prior still fails after the gap, so the first marker pass misses most of
    the passes after it (26 fixes), and the second, with the aided motion, finds them."""
    from sweepmap import rotations

    run = _run(HONEST["gyroscope hung 1 s"])
    tel = run.nav.telemetry
    rows = tel.source == "gap_tilt"
    assert rows.sum() == 3 and np.all(tel.fused[rows])
    t_fix = float(tel.time[rows][0])
    assert 25.9 < t_fix < 26.1
    f, tt = run.nav.filtered, run.session.truth.trajectory
    assert tt is not None
    k = int(np.searchsorted(f.time, t_fix))
    j = int(np.searchsorted(tt.time, f.time[k]))
    err = rotations.angle_between(f.quat_nb[k], tt.quat_nb[j])
    assert np.degrees(err) < 3.0
    b = run.nav.best
    truth = np.column_stack([np.interp(b.time, tt.time, tt.position_n[:, i]) for i in (0, 1)])
    assert np.max(np.hypot(*(b.position_n[:, :2] - truth).T)) < 1.0
    assert run.detection is not None and len(run.detection.fixes) >= 45


def test_every_reason_has_a_flag_bit() -> None:
    bits = [b for _, b in REASONS]
    assert len(set(bits)) == len(bits)
    assert all(b & (b - 1) == 0 for b in bits)


def test_clock_jump_is_told_from_a_dropout() -> None:
    """GIVEN a +0.2 s jump of the detector's clock at 30 s, THEN the clock check calls the
    gap a jump and moves the later stamps back by 0.2 s (to within the stamps' jitter), so
    the repaired stamps follow the truth's; GIVEN a 5 s detector dropout, THEN it calls that
    gap a dropout and keeps the stamps. Both by the marker rows' consistency, which must
    differ clearly (a jump of 0.2 s puts the fixes 10 cm off at sweep speed)."""
    jump = _run(HONEST["detector clock jump 0.2 s"])
    assert [c.decision for c in jump.clock] == ["clock jump"]
    (c,) = jump.clock
    assert 30.2 <= c.time < 30.25 and abs(c.excess_s - 0.2) < 0.005  # (plus its latency)
    assert c.consistent_moved >= 2 * max(c.consistent_kept, 1)
    det_raw, det = jump.raw.detector, jump.session.detector
    assert det_raw is not None and det is not None
    after = det_raw.time >= c.time
    np.testing.assert_allclose(det.time[after], det_raw.time[after] - c.excess_s)
    np.testing.assert_array_equal(det.time[~after], det_raw.time[~after])
    # the repaired stamps are continuous across the jump: one sample period
    period = float(np.median(np.diff(det.time)))
    k = int(np.argmax(after))
    assert abs(det.time[k] - det.time[k - 1] - period) < 0.2 * period + 1e-4

    drop = _run(HONEST["detector off 5 s"])
    assert [c.decision for c in drop.clock] == ["dropout"]
    (d,) = drop.clock
    assert d.consistent_kept > d.consistent_moved
    assert drop.session.detector is drop.raw.detector


def test_clock_repair_survives_a_rerun(tmp_path: object) -> None:
    """GIVEN the clock-jump run checkpointed as ``sweepmap process`` does, WHEN a rerun
    reads the checkpoint with the session as read, THEN it gets the repaired stamps back
    (a rerun from the imaging stage grids the samples where the navigation put them)."""
    from pathlib import Path

    from sweepmap.pipeline import _read_nav_checkpoint, _write_nav_checkpoint

    run = _run(HONEST["detector clock jump 0.2 s"])
    out = Path(str(tmp_path))
    _write_nav_checkpoint(run.raw, run.nav, out, [(c.time, c.shift_s) for c in run.clock])
    traj, session = _read_nav_checkpoint(run.raw, out)
    assert session.detector is not None and run.session.detector is not None
    np.testing.assert_array_equal(session.detector.time, run.session.detector.time)
    np.testing.assert_array_equal(traj.time, run.nav.best.time)
    assert "clock jump" in run.clock[0].describe()


def test_clock_jump_is_reported_by_the_validator(tmp_path: object) -> None:
    """GIVEN a detector clock jump of +0.2 s at 30 s, written to disk, THEN the session
    validator warns of the gap it leaves in the detector's stamps, at that time."""
    from pathlib import Path

    from sweepmap.io.session import write_session
    from sweepmap.io.validate import validate_session

    run = _run(HONEST["detector clock jump 0.2 s"])
    path = Path(str(tmp_path)) / "s"
    write_session(run.raw, path)
    found = [
        f
        for f in validate_session(path)
        if f.severity == "warning" and "detector" in f.file and "gap" in f.message
    ]
    assert found, "no gap warning for the detector stream"
    assert any("0.2" in f.message for f in found)


def test_saturated_survey_keeps_every_target_and_lists_its_areas(tmp_path: object) -> None:
    """GIVEN the saturated-detector session processed end to end (`process`), THEN the dig
    list holds a cannot-analyse row for every area of cannot_analyse.csv, every target of the
    fault-free run is still there (within 10 cm) or lies in such an area, and the report
    shows the areas."""
    from pathlib import Path

    import shapely

    from sweepmap.calibration.file import write_calibration
    from sweepmap.imaging.quality import read_areas
    from sweepmap.io.session import write_session
    from sweepmap.pipeline import process
    from sweepmap.targets.output import read_targets

    root = Path(str(tmp_path))
    write_calibration(_calibration(), root / "cal.toml")
    out = {}
    for name, faults in (("clean", ()), ("saturated", HONEST["detector saturated at 1 V"])):
        write_session(_run(faults).session, root / name)
        result = process(root / name, root / f"out-{name}", calibration=root / "cal.toml")
        assert not result.failed, result.stages
        out[name] = root / f"out-{name}"
    areas = read_areas(out["saturated"] / "cannot_analyse.csv")
    assert areas and {a["reason"] for a in areas} >= {"detector saturated"}
    t = read_targets(out["saturated"] / "targets.csv")
    assert sorted(t.target_id[t.is_area]) == sorted(str(a["area_id"]) for a in areas)
    assert set(t.category[t.is_area]) == {"cannot-analyse"}
    union = shapely.union_all([a["polygon"] for a in areas])
    objects = t.position_n[~t.is_area, :2]
    clean = read_targets(out["clean"] / "targets.csv")
    for p in clean.position_n[~clean.is_area, :2]:
        near = objects.size and np.min(np.hypot(*(objects - p).T)) < 0.10
        assert near or union.covers(shapely.Point(p)), f"target at {p} lost"
    html = (out["saturated"] / "report.html").read_text()
    assert "Cannot-analyse areas" in html and "detector saturated" in html
