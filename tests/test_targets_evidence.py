"""The tensor-fit likelihood (sweepmap.targets.evidence): a fit scored under its own covariance."""

from __future__ import annotations

import numpy as np
import pytest

from sweepmap.targets.evidence import TensorLikelihood, _coefficients, _tensors, tensor_features
from sweepmap.targets.invert import _principal
from sweepmap.targets.run import default_classifier
from sweepmap.types import HeadConfig

FREQ = HeadConfig().frequency_hz


@pytest.fixture(scope="module")
def like() -> TensorLikelihood:
    clf = default_classifier(HeadConfig(), ())
    return TensorLikelihood(n_draws=300, n_threat_queries=1000, n_novelty_queries=500).fit(
        clf, FREQ
    )


def _item_rows(like: TensorLikelihood, name: str) -> np.ndarray:
    clf = default_classifier(HeadConfig(), ())
    return np.flatnonzero(like.item_ == clf.item_names_.index(name))


def _cov(scale_m3: float, seed: int = 0) -> np.ndarray:
    """A random, full-rank covariance of the 12 coefficient parts with sd ~ scale."""
    a = np.random.default_rng(seed).normal(size=(12, 12))
    return (a @ a.T) / 12.0 * scale_m3**2


def test_tensor_features_match_the_scalar_principal_moments() -> None:
    # GIVEN random complex symmetric tensors WHEN featured in a batch THEN the principal
    # moments are those of invert._principal, one tensor at a time
    rng = np.random.default_rng(3)
    c = rng.normal(size=(20, 6)) + 1j * rng.normal(size=(20, 6)) * 0.2
    t = _tensors(c)
    assert np.allclose(_coefficients(t), c)
    f = tensor_features(t)
    for k in range(len(t)):
        p = np.abs(_principal(t[k]))
        assert f[k, 2] == pytest.approx(np.log10(p[0] / max(p[1], p[0] * 1e-2)), abs=1e-9)
        assert f[k, 0] == pytest.approx(np.log10(abs(np.trace(t[k]) / 3)), abs=1e-12)


def test_a_precisely_measured_mine_is_a_threat_and_a_ball_is_released(like) -> None:
    # GIVEN library instances measured with a tiny covariance (SNR in the thousands)
    tiny = _cov(1e-9)[None]
    mine = like.tensors_[_item_rows(like, "ap-mine-low-metal")[:5]]
    ball = like.tensors_[_item_rows(like, "ball-chrome-steel")[:5]]
    # WHEN scored
    ev_m = like.evaluate(mine, np.repeat(tiny, 5, 0), np.ones(5))
    ev_b = like.evaluate(ball, np.repeat(tiny, 5, 0), np.ones(5))
    # THEN the mines are threats and never releasable, the balls are releasable clutter
    assert np.all(ev_m.p_threat > 0.5) and not np.any(ev_m.releasable)
    assert np.all(ev_b.p_threat < 0.01) and np.all(ev_b.releasable)
    assert np.all(ev_m.known) and np.all(ev_b.known)


def test_a_covariance_that_hides_the_mine_releases_nothing(like) -> None:
    # GIVEN a covariance as large as a mine's whole moment: the fit cannot tell a mine from
    # a fragment WHEN a ball is scored with it THEN the threshold that would keep 99.9 % of
    # the mines is so low that the ball is not released
    big = _cov(3e-6)[None]
    ball = like.tensors_[_item_rows(like, "ball-chrome-steel")[:3]]
    ev = like.evaluate(ball, np.repeat(big, 3, 0), np.ones(3))
    assert np.all(ev.threshold < 0.05)
    assert not np.any(ev.releasable & (ev.p_threat > ev.threshold))


def test_the_per_target_threshold_keeps_the_recall_of_mines_measured_so() -> None:
    # GIVEN one covariance (a weak tensor fit: sd 1.5e-7 m^3 per coefficient part, about a
    # tenth of a mine's axial moment) and a recall target of 98 %
    clf = default_classifier(HeadConfig(), ())
    like = TensorLikelihood(
        n_draws=300, n_threat_queries=1000, n_novelty_queries=300, target_recall=0.98
    ).fit(clf, FREQ)
    cov = _cov(1.5e-7, seed=5)
    rng = np.random.default_rng(11)
    mines = like.tensors_[rng.choice(_item_rows(like, "ap-mine-low-metal"), 300)]
    # WHEN fresh mine estimates are drawn with that covariance and scored
    w, v = np.linalg.eigh(cov)
    root = v * np.sqrt(np.clip(w, 0, None))
    c = _coefficients(mines)
    x = np.concatenate([c.real, c.imag], axis=1) + rng.standard_normal((300, 12)) @ root.T
    est = _tensors(x[:, :6] + 1j * x[:, 6:])
    ev = like.evaluate(est, np.repeat(cov[None], 300, 0), np.ones(300))
    # THEN about 2 % fall below their threshold (binomial(300, 0.02): 99.9 % upper bound 15)
    below = int(np.sum(ev.p_threat < ev.threshold))
    print(f"mines below the per-target threshold: {below} of 300 (expected ~6)")
    assert below <= 15
    assert np.all(np.isfinite(ev.p_threat))


CARRIERS = (1021.0, 2042.0, 4085.0)


@pytest.fixture(scope="module")
def like_multitone() -> TensorLikelihood:
    clf = default_classifier(HeadConfig(), CARRIERS)
    return TensorLikelihood(n_draws=300, n_threat_queries=1000, n_novelty_queries=300).fit(
        clf, FREQ
    )


def test_a_multitone_likelihood_draws_the_spectra_of_its_own_instances(like_multitone) -> None:
    # GIVEN the likelihood of a multi-tone classifier
    like = like_multitone
    assert like.spectra_ is not None and like.spectra_.shape == (len(like.tensors_), 6)
    assert like.carriers_hz_ == CARRIERS
    # THEN the physics holds in its draws: a small steel mine's moment falls with frequency
    # (ratio to 8 kHz above 1 at 1 kHz), an aluminium ball's rises, and the phase of an
    # aluminium ball at 1 kHz is well above its phase at 8 kHz (closer to the resistive limit)
    mine = like.spectra_[_item_rows(like, "ap-mine-low-metal")]
    alu = like.spectra_[_item_rows(like, "ball-aluminium")]
    assert np.all(mine[:, 0] > 0) and np.all(alu[:, 0] < 0)
    assert np.median(alu[:, 1]) > 0.3


def test_a_contradicting_spectrum_lowers_the_tensor_evidence(like_multitone) -> None:
    # GIVEN mine instances measured with a covariance that leaves the tensor ambiguous
    # (p_threat 0.6-0.85 from the tensor alone), scored once with their own spectra and once
    # with those of brass balls (the tensor features unchanged)
    like = like_multitone
    rows = _item_rows(like, "ap-mine-low-metal")[:6]
    brass = _item_rows(like, "ball-brass")[:6]
    cov = np.repeat(_cov(1e-6)[None], 6, 0)
    sd = np.tile([0.03, 0.05], (6, 3))
    assert like.spectra_ is not None
    none = like.evaluate(like.tensors_[rows], cov, np.ones(6))
    own = like.evaluate(like.tensors_[rows], cov, np.ones(6), like.spectra_[rows], sd)
    foreign = like.evaluate(like.tensors_[rows], cov, np.ones(6), like.spectra_[brass], sd)
    # THEN the mines' own spectra confirm them and the brass spectra contradict them
    assert np.all((none.p_threat > 0.5) & (none.p_threat < 0.9))
    assert np.median(own.p_threat) >= np.median(none.p_threat)
    assert not np.any(own.releasable)
    assert np.all(foreign.p_threat < 0.01)
    # the novelty test stays on the tensor features: the same for both spectra
    np.testing.assert_array_equal(own.known, foreign.known)
    np.testing.assert_allclose(own.log_density, foreign.log_density)
    with pytest.raises(ValueError, match="spectral_sd"):
        like.evaluate(like.tensors_[rows], cov, np.ones(6), like.spectra_[rows])


def test_the_multitone_threshold_keeps_the_recall_of_mines_measured_so() -> None:
    # GIVEN one tensor covariance, a spectral sd per feature and a recall target of 98 %
    clf = default_classifier(HeadConfig(), CARRIERS)
    like = TensorLikelihood(
        n_draws=300, n_threat_queries=1000, n_novelty_queries=300, target_recall=0.98
    ).fit(clf, FREQ)
    assert like.spectra_ is not None
    cov = _cov(1.5e-7, seed=5)
    sd = np.array([0.05, 0.1, 0.04, 0.08, 0.03, 0.06])
    rng = np.random.default_rng(12)
    pick = rng.choice(_item_rows(like, "ap-mine-low-metal"), 300)
    # WHEN fresh mine estimates (tensor and spectra) are drawn with that noise and scored
    w, v = np.linalg.eigh(cov)
    root = v * np.sqrt(np.clip(w, 0, None))
    c = _coefficients(like.tensors_[pick])
    x = np.concatenate([c.real, c.imag], axis=1) + rng.standard_normal((300, 12)) @ root.T
    est = _tensors(x[:, :6] + 1j * x[:, 6:])
    spec = like.spectra_[pick] + rng.standard_normal((300, 6)) * sd
    ev = like.evaluate(est, np.repeat(cov[None], 300, 0), np.ones(300), spec, np.tile(sd, (300, 1)))
    # THEN about 2 % fall below their threshold (binomial(300, 0.02): 99.9 % upper bound 15)
    below = int(np.sum(ev.p_threat < ev.threshold))
    print(f"multi-tone mines below the per-target threshold: {below} of 300 (expected ~6)")
    assert below <= 15
