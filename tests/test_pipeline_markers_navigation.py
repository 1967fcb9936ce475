"""The markers and navigation stages in the loop, as `sweepmap process` runs them."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from sweepmap.calibration.file import write_calibration
from sweepmap.calibration.run import calibrate_session
from sweepmap.conventions import MARKER_FIX_COLUMNS, TARGET_COLUMNS, TRAJECTORY_OUTPUT_COLUMNS
from sweepmap.imaging import read_maps
from sweepmap.io.session import write_session
from sweepmap.pipeline import markers_and_navigation, process
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.targets import read_targets


@pytest.fixture(scope="module")
def calibration():
    return calibrate_session(simulate(load_scenario("calibration"))).calibration


@pytest.fixture(scope="module")
def session():
    return simulate(replace(load_scenario("pinpoint"), seed=5, duration_s=40.0))


def test_given_a_pinpoint_session_when_processed_then_markers_aid_the_navigation(
    session, calibration
):
    """GIVEN a simulated pinpoint session of a calibrated ADIS16405 with targets and soil,
    WHEN markers and navigation run in two passes, THEN most truth marker passes are found
    with the right marker, the aided trajectory beats the unaided prior by far, and its
    horizontal error is at the centimetre level."""
    det, prior, nav = markers_and_navigation(session, calibration)
    assert det is not None and prior is not None
    mp = session.truth.marker_passes
    tr = session.truth.trajectory
    matched = 0
    for t, mid in zip(mp.time, mp.marker_id, strict=True):
        k = np.flatnonzero(np.abs(det.fixes.time - t) < 0.1)
        matched += int(len(k) == 1 and det.fixes.marker_id[k[0]] == mid)
    assert matched >= 0.6 * len(mp.time)
    moving = tr.time > tr.time[0] + 6.0

    def rmse(traj):
        e = traj.position_n[moving, :2] - tr.position_n[moving, :2]
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

    # measured: aided 20.4 mm, unaided 81 mm (228 mm before the turns were detected on the
    # gyro less the static's mean rate; the aided was 25.0 mm then, under 0.2 x the prior)
    assert rmse(nav.best) < 0.03
    assert rmse(nav.best) < 0.3 * rmse(prior.best)
    fused = next(s for s in nav.sources if s.source == "marker_position")
    assert fused.n_fused >= len(det.fixes)  # two principal-axis rows per fix, most fused


def test_process_writes_marker_fixes_and_trajectory_with_the_contract_columns(
    session, calibration, tmp_path
):
    write_session(session, tmp_path / "s")
    write_calibration(calibration, tmp_path / "cal.toml")
    out = tmp_path / "out"
    result = process(tmp_path / "s", out, calibration=tmp_path / "cal.toml")
    assert not result.failed
    assert result.stages["markers"].startswith("done") and result.stages["navigation"].startswith(
        "done"
    )
    with (out / "marker_fixes.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == MARKER_FIX_COLUMNS and len(rows) > 10
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == TRAJECTORY_OUTPUT_COLUMNS
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["accuracy_against_truth"]["horizontal_rmse_m"] < 0.05
    assert any(name.startswith("markers/detection_") for name in manifest["outputs"])
    # the downstream stages run on the navigated trajectory: maps, the dig list, the report
    for stage in ("imaging", "targets", "report"):
        assert manifest["stages"][stage].startswith("done"), manifest["stages"][stage]
    maps = read_maps(out / "maps.nc")
    assert {"re", "im", "magnitude", "phase", "count", "std", "mask"} <= set(maps.data_vars)
    assert maps.attrs["ground_balanced"] and int(maps["count"].sum()) > 0
    targets = read_targets(out / "targets.csv")
    header = (out / "targets.csv").read_text().splitlines()[0].split(",")
    assert tuple(header[: len(TARGET_COLUMNS)]) == TARGET_COLUMNS
    # the preset's mine lies under the sweeps, 12 cm from a steel fragment and 9 cm from a
    # foil: their imprints overlap (one footprint), so the fits do not separate them
    # (docs/targets.md, limits); what must hold is the safety rule: the mine is inside the
    # head radius of a listed target that is not released as clutter
    mine = next(t for t in session.truth.targets if t.threat)
    dist = np.hypot(
        targets.position_n[:, 0] - mine.easting, targets.position_n[:, 1] - mine.northing
    )
    near = dist < 0.14
    assert near.any()
    assert np.all(targets.category[near] != "likely-clutter")
    for name in (
        "report.html",
        "targets.gpkg",
        "targets.geojson",
        "coaching.json",
        "maps_normalised.nc",
    ):
        assert (out / name).is_file() and name in manifest["outputs"]


def test_detection_plots_draw_the_fit_that_was_accepted(session, calibration):
    """The report's detection plot shows the motion-prior fit itself: the drawn curve follows
    the plotted samples to within a few noise sigmas (re and im), and the samples sit in the
    transit's time base (their time stamps less both latencies removed from the transit)."""
    import matplotlib.pyplot as plt

    from sweepmap.markers import plot_detection

    det, _, _ = markers_and_navigation(session, calibration)
    accepted = [d for d in det.detections if d.accepted][:5]
    assert accepted
    for d in accepted:
        fig = plot_detection(session, det, d)
        lines = fig.axes[0].lines
        data_re, data_im, fit_re, fit_im = (np.asarray(ln.get_ydata()) for ln in lines[:4])
        resid = np.concatenate([data_re - fit_re, data_im - fit_im])
        assert np.sqrt(np.mean(resid**2)) < 4.0 * det.noise_v
        assert det.latency is not None and abs(det.latency.latency_s) > 0.0
        latency = det.bank.latency_s + det.latency.latency_s
        t_plot = np.asarray(lines[0].get_xdata()) + d.params[0]
        stamps = session.detector.time[d.motion.index]
        assert np.allclose(t_plot, stamps - latency, rtol=0.0, atol=1e-9)
        plt.close(fig)


def test_a_session_without_a_magnetometer_finds_its_heading_from_the_markers(calibration, tmp_path):
    """GIVEN a pinpoint session whose IMU has no magnetometer (nothing references the
    heading: the unaided prior was 87 deg off and the marker stage found no fix), WHEN
    processed, THEN the marker stage searches the prior's heading, the navigation starts
    from it and is good to centimetres, every stage runs without a numpy RuntimeWarning (the
    ground balance's outlier clipping once took every sample and took the median of
    nothing), run.json says how the heading was found, and the trajectory's sd covers its
    error (docs/markers.md, 'Limits of the inputs'): the markers run a second time on the
    aided navigation's yaw, since fix lines drawn in the searched heading (good to a few
    degrees) had put 15 % of epochs outside 3 sigma."""
    import warnings

    sc = load_scenario("pinpoint", seed=3, duration_s=40.0)
    s = simulate(replace(sc, imu=replace(sc.imu, magnetometer=False)))
    assert s.imu.mag_i is None
    write_session(s, tmp_path / "s")
    write_calibration(calibration, tmp_path / "cal.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        result = process(tmp_path / "s", tmp_path / "out", calibration=tmp_path / "cal.toml")
    assert not result.failed
    assert any("searched the heading" in n for n in result.notes), result.notes
    with (tmp_path / "out" / "marker_fixes.csv").open() as fh:
        assert len(list(csv.reader(fh))) - 1 >= 15
    tr = s.truth.trajectory
    with (tmp_path / "out" / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["time"]) for r in rows])
    keep = t > 5.0
    z, e2 = [], np.zeros(int(keep.sum()))
    for axis, k in (("easting", 0), ("northing", 1)):
        est = np.array([float(r[axis]) for r in rows])[keep]
        sd = np.array([float(r[f"sd_{axis}"]) for r in rows])[keep]
        err = est - np.interp(t[keep], tr.time, tr.position_n[:, k])
        z.append(np.abs(err) / sd)
        e2 += err**2
    assert np.sqrt(np.mean(e2)) < 0.05
    assert np.mean(np.all(np.array(z) <= 3.0, axis=0)) >= 0.9


def test_turning_a_trajectory_about_its_start_keeps_its_shape() -> None:
    """The heading search's hypotheses: a turned trajectory keeps every distance from its
    start, its speeds and its tilt, and its heading grows by the turn."""
    from sweepmap import rotations
    from sweepmap.pipeline import _rotated_about_start
    from sweepmap.sim.truth import truth_navigation

    sc = replace(load_scenario("pinpoint", seed=2, duration_s=10.0), reference_passes=())
    s = simulate(sc)
    traj = truth_navigation(s, sc)
    psi = np.radians(75.0)
    out = _rotated_about_start(traj, float(psi))
    d0 = np.linalg.norm(traj.position_n - traj.position_n[0], axis=1)
    np.testing.assert_allclose(np.linalg.norm(out.position_n - out.position_n[0], axis=1), d0)
    np.testing.assert_allclose(
        np.linalg.norm(out.velocity_n, axis=1), np.linalg.norm(traj.velocity_n, axis=1)
    )
    np.testing.assert_allclose(out.position_n[:, 2], traj.position_n[:, 2])
    y0, p0, r0 = rotations.to_euler(traj.quat_nb)
    y1, p1, r1 = rotations.to_euler(out.quat_nb)
    np.testing.assert_allclose(p1, p0, atol=1e-12)
    np.testing.assert_allclose(r1, r0, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (y1 - y0 - psi))), 0.0, atol=1e-12)
    assert np.all(out.quat_nb[:, 0] >= 0.0)


def test_a_poorly_fitting_candidate_at_the_first_pass_gives_no_fix(calibration):
    """GIVEN pinpoint seed 19, whose first passes run at 135-140 mm (above the identification
    range) and where a candidate 0.3 s before the first pass fitted M1 with a reduced
    chi-square of 2.6 and a raw margin of 18.7 sigma^2 over M2, WHEN markers and navigation
    run, THEN the margin, taken in units of the fit's own scatter (18.7 / 2.6 = 7 < 15),
    rejects it: every fix lies within 0.1 s of a truth pass of the marker it names, and the
    navigation, which had been pulled 0.3 m (RMS) off by that one fix, stays within 0.1 m."""
    session = simulate(replace(load_scenario("pinpoint"), seed=19))
    det, _, nav = markers_and_navigation(session, calibration)
    assert det is not None and session.truth is not None
    passes = session.truth.marker_passes
    assert passes is not None
    fx = det.fixes
    assert len(fx) >= 30
    for t, mid in zip(fx.time, fx.marker_id, strict=True):
        k = int(np.argmin(np.abs(passes.time - t)))
        assert abs(passes.time[k] - t) < 0.1 and passes.marker_id[k] == mid
    best, tr = nav.best, session.truth.trajectory
    truth = np.column_stack([np.interp(best.time, tr.time, tr.position_n[:, k]) for k in (0, 1)])
    assert float(np.max(np.hypot(*(best.position_n[:, :2] - truth).T))) < 0.1


def test_an_identified_fit_gives_way_to_a_better_fitting_imprint_it_overlaps(calibration):
    """GIVEN pinpoint seed 19 with the fit's velocity error held to the prior's own sd
    (``dv_sd_floor_m_s`` 0.01 m/s), under which the candidate 0.3 s before the first pass
    fits M1 with chi-square 2.65 and a margin of 62.6 over M2 (24 > 15 in units of its
    scatter), so every test of its own passes, WHEN markers and navigation run, THEN it gives
    no fix: the true pass's M2 fit in the same samples fits better (chi-square 0.47; itself
    unidentified, margin 5.6), and two markers' imprints cannot overlap. Every fix lies
    within 0.1 s of a truth pass of the marker it names and the navigation stays within
    0.1 m (that one fix had pulled it 0.3 m off, docs/markers.md)."""
    from sweepmap.markers import MarkerConfig

    session = simulate(replace(load_scenario("pinpoint"), seed=19))
    cfg = MarkerConfig(dv_sd_floor_m_s=0.01, motion_speed_sd_floor_rel=0.02)
    det, _, nav = markers_and_navigation(session, calibration, marker_config=cfg)
    assert det is not None and session.truth is not None
    passes = session.truth.marker_passes
    assert passes is not None

    def on_a_pass(t: float, mid: str) -> bool:
        k = int(np.argmin(np.abs(passes.time - t)))
        return bool(abs(passes.time[k] - t) < 0.1 and passes.marker_id[k] == mid)

    # the scenario: an accepted detection that is no pass of its marker
    assert any(d.accepted and not on_a_pass(d.params[0], d.marker_id) for d in det.detections)
    assert len(det.fixes) >= 30
    assert all(on_a_pass(t, m) for t, m in zip(det.fixes.time, det.fixes.marker_id, strict=True))
    best, tr = nav.best, session.truth.trajectory
    truth = np.column_stack([np.interp(best.time, tr.time, tr.position_n[:, k]) for k in (0, 1)])
    assert float(np.max(np.hypot(*(best.position_n[:, :2] - truth).T))) < 0.1
