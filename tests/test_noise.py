"""Allan-deviation noise characterisation (IEEE Std 952) on synthetic static data with known
white noise, bias instability (flicker, built from Gauss-Markov processes) and rate random
walk, and on the Xsens recording's initial static period."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sweepmap.calibration.noise import (
    FLICKER_FLOOR,
    characterise_noise,
    noise_parameters,
    sample_rate,
)
from sweepmap.conventions import DEG
from sweepmap.sim import sensors

FS = 100.0
XSENS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imu_tk-xsens"


def _white(rng: np.random.Generator, n: int, density: float) -> np.ndarray:
    return rng.normal(0.0, density * math.sqrt(FS), (n, 3))


def _flicker(rng: np.random.Generator, n: int, sigma: float, per_decade: int = 2):
    """Sum of Gauss-Markov processes with correlation times 1 s ... 1000 s, ``per_decade`` per
    decade, each of sd sigma: a 1/f rate PSD over that band with
    ``S(f) = B^2 / (2 pi f)``, ``B = sigma sqrt(pi per_decade / ln 10)`` (two-sided PSD of
    one process ``2 sigma^2 tau / (1 + (2 pi f tau)^2)``, summed as an integral over ln tau)."""
    out = np.zeros((n, 3))
    for tau in 10.0 ** np.arange(0.0, 3.0 + 1e-9, 1.0 / per_decade):
        out += sensors.gauss_markov(rng, n, 1.0 / FS, sigma, float(tau))
    return out, sigma * math.sqrt(math.pi * per_decade / math.log(10.0))


def test_white_noise_density() -> None:
    rng = np.random.default_rng(1)
    n_true = 0.05 * DEG  # ADIS16405 gyro, rad/s/sqrt(Hz)
    t = np.arange(60_000) / FS
    rep = characterise_noise(t, _white(rng, t.size, n_true), unit="rad/s")
    assert rep.rate_hz == pytest.approx(FS)
    assert rep.duration_s == pytest.approx(600.0)
    np.testing.assert_allclose(rep.white_noise, n_true, rtol=0.03)
    for a in rep.axes:
        # a white-noise curve falls as N / sqrt(tau) all the way: no floor, no rate random walk
        np.testing.assert_allclose(a.adev, n_true / np.sqrt(a.taus), rtol=0.35)
        assert not a.bias_instability_resolved
        assert math.isnan(a.rate_random_walk)


def test_white_noise_and_bias_instability() -> None:
    rng = np.random.default_rng(2)
    n = int(1200 * FS)  # 20 min
    n_true = 0.05 * DEG
    flicker, b_true = _flicker(rng, n, 0.01 * DEG)
    rep = characterise_noise(None, _white(rng, n, n_true) + flicker, rate_hz=FS, unit="rad/s")
    print(
        f"\nN/N_true {np.round(rep.white_noise / n_true, 3)}, B/B_true "
        f"{np.round(rep.bias_instability / b_true, 2)} (B_true {b_true / DEG:.4f} deg/s)"
    )
    np.testing.assert_allclose(rep.white_noise, n_true, rtol=0.10)
    ratio = rep.bias_instability / b_true
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5))
    assert all(a.bias_instability_resolved for a in rep.axes)
    # the floor is 0.664 B by definition of B
    for a in rep.axes:
        assert a.adev.min() == pytest.approx(FLICKER_FLOOR * a.bias_instability)


def test_rate_random_walk() -> None:
    rng = np.random.default_rng(3)
    n = int(1200 * FS)
    n_true, k_true = 0.05 * DEG, 3e-4  # rad/s/sqrt(Hz), rad/s/sqrt(s)
    walk = np.cumsum(rng.normal(0.0, k_true / math.sqrt(FS), (n, 3)), axis=0)
    rep = characterise_noise(None, _white(rng, n, n_true) + walk, rate_hz=FS)
    print(f"\nN/N_true {np.round(rep.white_noise / n_true, 3)}, K/K_true "
          f"{np.round(rep.rate_random_walk / k_true, 3)}")  # fmt: skip
    np.testing.assert_allclose(rep.white_noise, n_true, rtol=0.10)
    np.testing.assert_allclose(rep.rate_random_walk, k_true, rtol=0.25)


def test_adis16405_gyroscope_model() -> None:
    """The simulator's ADIS16405 gyro (white 0.05 deg/s/sqrt(Hz), 0.05 deg/s LSB, first-order
    Gauss-Markov in-run bias 0.007 deg/s over 100 s) over 20 min."""
    spec = sensors.ADIS16405.gyroscope
    rng = np.random.default_rng(4)
    triad = sensors.draw_triad(spec, rng, rng)
    gyro, _ = sensors.measure_triad(np.zeros((int(1200 * FS), 3)), triad, spec, FS, rng)
    rep = characterise_noise(None, gyro, rate_hz=FS, unit="rad/s")
    print(
        f"\nADIS16405 gyro: N {np.round(rep.white_noise / DEG, 4)} deg/s/sqrt(Hz) (truth 0.05), "
        f"B {np.round(rep.bias_instability / DEG, 4)} deg/s at "
        f"{[round(a.bias_instability_tau) for a in rep.axes]} s (GM sd 0.007 deg/s), "
        f"resolved {[a.bias_instability_resolved for a in rep.axes]}"
    )
    np.testing.assert_allclose(rep.white_noise, spec.noise_density, rtol=0.10)
    # 20 min barely reach the Gauss-Markov bump (1.9 tau_c = 190 s): B is of the right order
    assert np.all(rep.bias_instability < 3 * spec.bias_instability)


def test_sample_rate_and_noise_parameters() -> None:
    t = np.arange(1000) * 0.01 + 5.0
    assert sample_rate(t) == pytest.approx(100.0)
    with pytest.raises(ValueError, match="increasing"):
        sample_rate(t[::-1])
    rng = np.random.default_rng(5)
    acc = characterise_noise(t, _white(rng, 1000, 5e-3), unit="m/s^2")
    gyro = characterise_noise(t, _white(rng, 1000, 1e-3), unit="rad/s")
    params = noise_parameters(acc, gyro)
    np.testing.assert_allclose(params.acc_noise_density, acc.white_noise)
    np.testing.assert_allclose(params.gyro_bias_instability, gyro.bias_instability)
    assert np.all(np.isnan(params.mag_noise_density))
    assert params.duration_s == pytest.approx(10.0)
    assert "N =" in acc.summary()


@pytest.mark.skipif(not XSENS.is_dir(), reason=f"shared data not found at {XSENS}")
def test_xsens_initial_static_period() -> None:
    """The first 45 s of the Xsens recording (static) in SI units with the nominal scales
    (415 counts per m/s^2, 4770 counts per rad/s; SOURCE.txt)."""
    figures = {}
    for name, counts_per_unit, unit in (("acc", 415.0, "m/s^2"), ("gyro", 4770.0, "rad/s")):
        data = np.loadtxt(XSENS / f"xsens_{name}.mat")
        t = data[:, 0]
        static = t - t[0] < 45.0
        rep = characterise_noise(t[static], data[static, 1:] / counts_per_unit, unit=unit)
        figures[name] = rep
        print(f"\nXsens {name}, 45 s static:\n{rep.summary()}")
    acc_n, gyro_n = figures["acc"].white_noise, figures["gyro"].white_noise
    # MEMS-grade figures (Xsens MTi class: ~1e-3 m/s^2/sqrt(Hz), ~1e-3 rad/s/sqrt(Hz))
    assert np.all((acc_n > 1e-4) & (acc_n < 1e-2))
    assert np.all((gyro_n > 1e-4) & (gyro_n < 1e-2))
