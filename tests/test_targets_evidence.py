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
