"""A multi-tone survey end to end (issue 7, integration with navigation): the simulator's
extra carriers, their georeferencing, ground balance and maps, the moments at each carrier and
the spectral features of the classifier."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sweepmap.conventions import carrier_columns
from sweepmap.imaging import GroundBalance, balance_carriers, georeference, grid_samples
from sweepmap.imaging.output import read_maps, write_maps
from sweepmap.physics import head as headmod
from sweepmap.physics import objects
from sweepmap.sim.scenario import RandomTargets, load_scenario
from sweepmap.sim.simulate import detector_signals, simulate
from sweepmap.sim.targets import Part
from sweepmap.sim.truth import truth_navigation
from sweepmap.targets.classify import ThreatClassifier, features_from_inversion
from sweepmap.targets.invert import difference_noise
from sweepmap.targets.spectral import carrier_moments, spectral_features
from sweepmap.types import (
    FLAG_NOT_FINITE,
    DetectorData,
    HeadConfig,
    PositionedSamples,
)

CARRIERS = (1021.0, 2042.0, 4085.0)


def _sphere_part(material: str, diameter: float, depth: float) -> Part:
    return Part(np.array([0.0, 0.0, -depth]), objects.sphere(diameter, material), np.eye(3))


def _raster(n: int = 41, height: float = 0.06) -> tuple[np.ndarray, np.ndarray]:
    """Head poses on a level raster over the origin (no noise)."""
    g = np.linspace(-0.12, 0.12, n)
    e, nn = np.meshgrid(g, g)
    pos = np.stack([e.ravel(), nn.ravel(), np.full(e.size, height)], axis=1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(pos), 1))
    return pos, quat


def test_detector_signals_equal_the_head_response_at_each_carrier() -> None:
    # GIVEN a chrome-steel ball under a head at several poses
    head = headmod.build_head(HeadConfig())
    part = _sphere_part("chrome-steel", 0.02, 0.05)
    pos, quat = _raster(9)
    # WHEN the simulator computes all carriers with one set of coil fields
    out = detector_signals(head, [part], pos, quat, (8170.0, *CARRIERS))
    # THEN each row is the head model's response at that carrier (physics.head.response)
    for k, f in enumerate((8170.0, *CARRIERS)):
        head_f = headmod.at_frequency(head, f)
        points_b = part.position_n - pos  # level head at identity attitude: body = site
        want = headmod.response(head_f, points_b, part.moment_n(f))
        np.testing.assert_allclose(out[k], want, rtol=1e-10, atol=1e-15)
    # and the induction factor omega shows: a lossless-permeable part's signal grows with f
    assert np.max(np.abs(out[0])) > np.max(np.abs(out[1]))


def test_extra_carriers_leave_the_main_channel_unchanged() -> None:
    sc = load_scenario("pinpoint", seed=2, duration_s=8.0)
    single = simulate(sc)
    multi = simulate(replace(sc, detector=replace(sc.detector, carriers_hz=CARRIERS)))
    assert single.detector is not None and multi.detector is not None
    np.testing.assert_array_equal(single.detector.signal, multi.detector.signal)
    assert sorted(multi.detector.carriers) == list(CARRIERS)
    # each carrier has its own noise: no two channels are copies
    c = multi.detector.carriers
    assert not np.allclose(c[CARRIERS[0]], c[CARRIERS[1]])


def _positioned(signal: np.ndarray, carriers: dict[float, np.ndarray]) -> PositionedSamples:
    n = len(signal)
    pos, quat = _raster(math.isqrt(n))
    return PositionedSamples(
        time=np.arange(n) * 0.02,
        signal=signal,
        position_n=pos,
        quat_nb=quat,
        position_sd_n=np.full((n, 3), 1e-3),
        height=pos[:, 2].copy(),
        flag=np.zeros(n, dtype=np.int64),
        carriers=carriers,
    )


def test_a_bad_carrier_sample_is_flagged_not_dropped() -> None:
    n = 200
    carrier = np.ones(n, complex)
    carrier[17] = np.nan
    sc = load_scenario("pinpoint", seed=3, duration_s=5.0)
    session = simulate(sc)
    traj = truth_navigation(session, sc)
    assert session.detector is not None
    det = DetectorData(session.detector.time[:n], np.ones(n, complex), carriers={2042.0: carrier})
    ps = georeference(det, traj, time_offset=0.0, full_scale_v=None)
    assert len(ps.time) == n  # every sample keeps its row
    assert ps.flag[17] & FLAG_NOT_FINITE
    assert np.count_nonzero(ps.flag & FLAG_NOT_FINITE) == 1
    assert set(ps.carriers) == {2042.0}
    sub = ps.select(np.arange(10, 20))
    assert len(sub.carriers[2042.0]) == 10 and np.isnan(sub.carriers[2042.0][7])


def test_maps_hold_every_carrier_on_the_same_cells(tmp_path) -> None:
    rng = np.random.default_rng(0)
    n = 41 * 41
    main = rng.normal(size=n) + 1j * rng.normal(size=n)
    other = 2.0 * main + 0.5j
    ps = _positioned(main, {2042.0: other})
    ds = grid_samples(ps, spacing=0.01)
    re_name, im_name = carrier_columns(2042.0)
    assert {re_name, im_name, "magnitude_2042", "phase_2042"} <= set(ds.data_vars)
    # a linear map of the samples is the same linear map of the cell means
    np.testing.assert_allclose(ds[re_name], 2.0 * ds["re"], equal_nan=True)
    np.testing.assert_allclose(ds[im_name], 2.0 * ds["im"] + 0.5, equal_nan=True)
    back = read_maps(write_maps(ds, tmp_path / "maps.nc"))
    np.testing.assert_allclose(back[re_name], ds[re_name], equal_nan=True)
    assert list(back.attrs["carriers_hz"]) == [2042.0]


def test_each_carrier_is_ground_balanced_with_its_own_soil() -> None:
    # GIVEN a survey over soil recorded at two extra carriers
    sc = load_scenario("pinpoint", seed=4, duration_s=30.0)
    sc = replace(
        sc,
        targets=(),
        random_targets=RandomTargets(),
        markers=(),
        reference_passes=(),
        detector=replace(sc.detector, carriers_hz=(2042.0, 4085.0)),
    )
    session = simulate(sc)
    assert session.detector is not None
    ps = georeference(session.detector, truth_navigation(session, sc), time_offset=0.0)
    head = headmod.build_head(session.config.head)
    # WHEN every carrier is balanced
    balanced = GroundBalance().fit_transform(ps, head)
    balanced, fits = balance_carriers(ps, balanced, head)
    # THEN each carrier's soil is removed down to about the white noise (its residual is the
    # soil's heterogeneity and roughness, a few mV here)
    ok = ps.flag == 0
    for f in (2042.0, 4085.0):
        raw = ps.carriers[f][ok]
        before = np.sqrt(np.mean(np.abs(raw - np.mean(raw)) ** 2))
        after = np.sqrt(np.mean(np.abs(balanced.carriers[f][ok]) ** 2))
        white = math.sqrt(2.0) * difference_noise(raw)  # complex RMS of the white noise
        assert after < 0.8 * before, (f, before, after)
        assert after < 1.5 * white, (f, after, white)
        assert fits[f].soil_estimated_


@pytest.mark.parametrize(("material", "diameter"), [("aluminium", 0.02), ("chrome-steel", 0.02)])
def test_carrier_moments_recover_a_sphere_spectrum(material: str, diameter: float) -> None:
    # GIVEN noise-free samples of a ball at a known position at four carriers
    head = headmod.build_head(HeadConfig())
    part = _sphere_part(material, diameter, 0.04)
    pos, quat = _raster(41)
    sig = detector_signals(head, [part], pos, quat, (8170.0, *CARRIERS))
    ps = _positioned(sig[0], {f: sig[k + 1] for k, f in enumerate(CARRIERS)})
    # WHEN the moments are fitted at the ball's position
    cm = carrier_moments(ps, head, part.position_n[None, :])
    # THEN they are the ball's isotropic polarisability at each carrier
    want = [part.moment_n(f)[0, 0] for f in (8170.0, *CARRIERS)]
    np.testing.assert_allclose(cm.moment_main[0], want[0], rtol=1e-6)
    np.testing.assert_allclose(cm.moment[0], want[1:], rtol=1e-6)
    np.testing.assert_allclose(
        cm.features()[0],
        spectral_features(np.array([want[0]]), np.array([want[1:]]))[0],
        atol=1e-6,
    )
    # a ferrous ball's moment falls with frequency, a non-ferrous one's grows
    ratio = cm.features()[0, 0]  # log10 |M(1 kHz) / M(8 kHz)|
    assert (ratio > 0) == (material == "chrome-steel")


def test_the_spectra_tell_the_library_items_apart_better() -> None:
    # GIVEN the multi-tone classifier and noise-free draws of every library item, scored
    # with their main-carrier features only (spectra missing: integrated out) and with their
    # own spectra
    clf = ThreatClassifier(head=HeadConfig(), carriers_hz=CARRIERS, n_calibration=4000).fit()
    rng = np.random.default_rng(2)
    d = clf.draw_library(np.full(len(clf.item_names_), 60), rng, noisy=False)
    x = d.iso
    moment = 10.0 ** x[:, 0] * np.exp(1j * x[:, 1])
    snr = np.full(len(x), 100.0)
    csnr = np.full((len(x), len(CARRIERS)), 30.0)
    own = features_from_inversion(moment, None, snr, x[:, 4:], csnr)
    main = features_from_inversion(moment, None, snr, np.full_like(x[:, 4:], np.nan), csnr)
    # WHEN the item posteriors are computed
    rows = np.arange(len(x))
    p_own = clf.item_posterior(own)[rows, d.item]
    p_main = clf.item_posterior(main)[rows, d.item]
    # THEN the spectra raise the posterior of the true item on average (log score), and the
    # non-ferrous balls, which the main carrier's phase alone confuses with one another,
    # are told apart (aluminium, brass: the induction curve moves with the conductivity)
    assert np.mean(np.log(np.maximum(p_own, 1e-300))) > np.mean(np.log(np.maximum(p_main, 1e-300)))
    for name in ("ball-aluminium", "ball-brass"):
        sel = d.item == clf.item_names_.index(name)
        assert np.median(p_own[sel]) > max(0.98, np.median(p_main[sel])), name
    # the novelty test scores the main features only: the same with or without spectra
    np.testing.assert_array_equal(clf.known(own), clf.known(main))
    # and without spectral features the classifier refuses (it was fitted for three carriers)
    plain = features_from_inversion(moment, None, snr)
    with pytest.raises(ValueError, match="extra carriers"):
        clf.predict_proba(plain)
    assert np.all(np.isfinite(clf.predict_proba(main)))


def test_spectral_features_are_computed_in_the_targets_stage() -> None:
    from sweepmap.pipeline import image_session
    from sweepmap.sim.scenario import TargetSpec
    from sweepmap.targets import characterise_targets

    sc = load_scenario("pinpoint", seed=5, duration_s=25.0)
    ball = TargetSpec(
        id="B", kind="sphere", material="aluminium", diameter_m=0.025, easting=0.0,
        northing=0.0, depth_m=0.03,
    )
    sc = replace(
        sc,
        targets=(ball,),
        random_targets=RandomTargets(),
        reference_passes=(),
        detector=replace(sc.detector, carriers_hz=CARRIERS),
    )
    session = simulate(sc)
    im = image_session(session, truth_navigation(session, sc))
    assert sorted(im.balanced.carriers) == list(CARRIERS)
    a = characterise_targets(
        im.balanced, im.maps, im.head, markers=session.markers,
        soil_shape=im.balance.height_law(im.balanced),
    )
    assert a.spectra is not None and a.classifier.carriers_hz == CARRIERS
    d = np.hypot(a.targets.position_n[:, 0], a.targets.position_n[:, 1])
    j = int(np.argmin(d))
    assert d[j] < 0.02
    feats = a.spectra.features()[a.fit_index[j]]
    true = [objects.sphere(0.025, "aluminium").moment_tensor(f)[0, 0] for f in (8170.0, *CARRIERS)]
    want = spectral_features(np.array([true[0]]), np.array([true[1:]]))[0]
    # ratio within 0.1 decade and phase within 0.15 rad at every carrier (noise, soil, drift)
    np.testing.assert_allclose(feats[0::2], want[0::2], atol=0.1)
    np.testing.assert_allclose(feats[1::2], want[1::2], atol=0.15)


def test_spectral_features_are_free_of_a_common_geometry_factor() -> None:
    # GIVEN the moments of a ball at four carriers, and the same scaled by a real factor of
    # either sign (what a fixed-position isotropic fit reports for an elongated object: its
    # sweeps weight the axes unevenly, the same at every carrier)
    ball = objects.sphere(0.02, "aluminium")
    m = np.array([ball.moment_tensor(f)[0, 0] for f in (8170.0, *CARRIERS)])
    feats = spectral_features(m[:1], m[None, 1:])[0]
    for g in (0.3, -0.3, -2.0):
        # WHEN the features are computed THEN the factor cancels, its sign included
        np.testing.assert_allclose(spectral_features(g * m[:1], g * m[None, 1:])[0], feats)
    # and the phase is that of the ratio to the main carrier
    np.testing.assert_allclose(feats[1::2], np.angle(m[1:] / m[0]))
