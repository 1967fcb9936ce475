"""Markers stage: physics identities, templates, detection on reference passes, outputs."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sweepmap import rotations
from sweepmap.conventions import MARKER_FIX_COLUMNS
from sweepmap.markers import (
    LearnedTemplates,
    PhysicsTemplates,
    detect_markers,
    kernel,
    model,
    plot_detection,
    write_marker_fixes,
)
from sweepmap.markers.detect import estimate_noise
from sweepmap.markers.templates import FieldGrid, grid_template
from sweepmap.physics import head as headmod
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.types import HeadConfig, MarkerSpec, Session


@pytest.fixture(scope="module")
def markers_session() -> Session:
    """A short pinpoint session (10 s) with its reference passes M1, M2, sphere10."""
    return simulate(replace(load_scenario("pinpoint"), seed=3, duration_s=10.0))


@pytest.fixture(scope="module")
def markers_bank(markers_session: Session):  # type: ignore[no-untyped-def]
    return (
        PhysicsTemplates(heights=(0.07, 0.09, 0.11), laterals=(0.0, 0.03), tilts=(0.0,))
        .fit(markers_session.config.head, markers_session.markers)
        .bank_
    )


def _centred(ref: Session, markers: tuple[MarkerSpec, ...]) -> Session:
    """A reference pass with the survey's markers re-centred at the carriage origin."""
    return replace(ref, markers=tuple(replace(m, easting=0.0, northing=0.0) for m in markers))


def test_forward_model_reproduces_the_reference_pass(markers_session: Session) -> None:
    # GIVEN the M1 reference pass (lab stand, truth poses) WHEN the forward model is evaluated
    # along the truth THEN the residual is the detector noise (10 mV) plus a slow drift
    ref = markers_session.references["M1"]
    head = headmod.build_head(ref.config.head)
    tr, det = ref.truth.trajectory, ref.detector  # type: ignore[union-attr]
    assert det is not None
    t = det.time - 0.004
    pos = np.column_stack([np.interp(t, tr.time, tr.position_n[:, k]) for k in range(3)])
    rot = np.repeat(rotations.as_matrix(tr.quat_nb[:1]), len(t), axis=0)
    mk = ref.markers[0]
    m = model.imprint_from_poses(head, mk.discs, model.disc_offsets(4, mk.pitch_m), pos, rot)
    res = det.signal - m
    res = (
        res
        - np.polyval(np.polyfit(t, res.real, 1), t)
        - 1j * np.polyval(np.polyfit(t, res.imag, 1), t)
    )
    assert np.std(res.real) < 0.013
    assert np.abs(m).max() > 0.3


def test_imprint_symmetries() -> None:
    # the double-D response is even in the lateral offset; a reversed pass reads the reversed code
    head = headmod.build_head()
    mk = MarkerSpec("A", "FeAlFeFe", 0.05, 0.0, 0.0)
    rev = MarkerSpec("B", "FeFeAlFe", 0.05, 0.0, 0.0)
    s = np.linspace(-0.3, 0.3, 61)
    a = model.imprint(head, mk, s, 0.1, 0.04)
    assert np.allclose(a, model.imprint(head, mk, s, 0.1, -0.04), atol=1e-9)
    assert np.allclose(a[::-1], model.imprint(head, rev, s, 0.1, 0.04), atol=1e-9)


def test_field_grid_matches_exact_physics() -> None:
    head = headmod.build_head()
    grid = FieldGrid.build(head)
    mk = MarkerSpec("M", "FeAlFeAl", 0.05, 0.0, 0.0)
    s = np.linspace(-0.3, 0.3, 121)
    for h, lat, tilt, yaw in [(0.09, 0.0, 0.0, 0.0), (0.12, 0.05, 0.2, 0.15)]:
        exact = model.imprint(head, mk, s, h, lat, tilt, 0.0, yaw)
        approx = grid_template(grid, mk, 8170.0, s, h, lat, tilt, yaw)
        assert np.max(np.abs(exact - approx)) < 0.02 * np.max(np.abs(exact))
    assert kernel.grid_imprint is not None


def test_noise_estimate_is_unbiased_on_white_noise() -> None:
    rng = np.random.default_rng(0)
    z = rng.normal(0, 0.01, 20000) + 1j * rng.normal(0, 0.01, 20000)
    assert estimate_noise(z) == pytest.approx(0.01, rel=0.05)


@pytest.mark.parametrize(
    "name",
    [
        "M1",
        pytest.param(
            "M2",
            marks=pytest.mark.xfail(
                reason="known: the fit can settle in a low-head/low-gain local optimum "
                "(6 mm transit error on seed 3); see docs/markers.md",
                strict=False,
            ),
        ),
    ],
)
def test_reference_pass_is_detected_identified_and_localised(
    markers_session: Session,
    markers_bank,
    name: str,  # type: ignore[no-untyped-def]
) -> None:
    # GIVEN a lab-stand pass at 0.2 m/s, 90 mm WHEN detected with physics templates
    ref = _centred(markers_session.references[name], markers_session.markers)
    res = detect_markers(ref, templates=markers_bank)
    # THEN one fix, the right marker, the transit within 3 mm and the speed within 3 %
    mp = ref.truth.marker_passes  # type: ignore[union-attr]
    assert mp is not None
    assert list(res.fixes.marker_id) == [name]
    assert abs(res.fixes.time[0] - mp.time[0]) * 0.2 < 0.003
    assert res.fixes.speed[0] == pytest.approx(0.2, rel=0.03)
    assert res.fixes.sd_along[0] > 0


def test_a_sphere_is_not_a_marker(markers_session: Session, markers_bank) -> None:  # type: ignore[no-untyped-def]
    ref = _centred(markers_session.references["sphere10"], markers_session.markers)
    res = detect_markers(ref, templates=markers_bank)
    assert len(res.fixes) == 0


def test_learned_templates_recover_a_smaller_head() -> None:
    # GIVEN reference passes recorded with a 260 mm head, the session claiming 280 mm
    sc = load_scenario("pinpoint")
    sc = replace(sc, seed=5, duration_s=6.0, head=replace(sc.head, diameter_m=0.26))
    ses = simulate(sc)
    est = LearnedTemplates(heights=(0.09,), laterals=(0.0,), tilts=(0.0,))
    est.fit(ses.references, ses.markers, HeadConfig())
    # THEN the fitted diameter is the true one and the latency the detector's 4 ms
    assert est.diameter_m_ == pytest.approx(0.26, abs=0.004)
    assert est.latency_s_ == pytest.approx(0.004, abs=0.002)
    assert est.bank_.source == "learned"
    assert max(est.residual_rms_.values()) < 0.02


def test_marker_fixes_csv_and_plot(
    markers_session: Session,
    markers_bank,
    tmp_path: Path,  # type: ignore[no-untyped-def]
) -> None:
    ref = _centred(markers_session.references["M1"], markers_session.markers)
    res = detect_markers(ref, templates=markers_bank)
    path = write_marker_fixes(res.fixes, tmp_path / "marker_fixes.csv")
    with path.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == MARKER_FIX_COLUMNS
    assert len(rows) == len(res.fixes) + 1
    assert math.isclose(float(rows[1][0]), float(res.fixes.time[0]))
    fig = plot_detection(ref, res, res.detections[0], tmp_path / "det.png")
    assert (tmp_path / "det.png").stat().st_size > 1000
    assert fig.axes


def test_detect_needs_a_detector_and_markers(markers_session: Session) -> None:
    with pytest.raises(ValueError, match="markers"):
        detect_markers(replace(markers_session, markers=()))
    with pytest.raises(ValueError, match="detector"):
        detect_markers(replace(markers_session, detector=None))
