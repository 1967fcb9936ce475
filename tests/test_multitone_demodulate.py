"""Demodulation of issue 7: exact amplitudes over whole periods, streaming equals batch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sweepmap.multitone.demodulate import (
    StreamingDemodulator,
    block_length,
    concatenate,
    demodulate,
    object_spectrum,
    recording_spectrum,
)
from sweepmap.multitone.reception import ReceptionSetup, simulate_recording
from sweepmap.multitone.waveform import sinc_excitation, single_tone

FS = 1e6
PERIOD = 2e-3
CARRIERS = np.arange(500.0, 10_000.0, 1000.0)


def _multisine(n: int, amps: np.ndarray, phases: np.ndarray, extra: float = 0.0) -> np.ndarray:
    t = np.arange(n) / FS
    x = np.zeros(n)
    for f, a, p in zip(CARRIERS, amps, phases, strict=True):
        x += a * np.cos(2 * math.pi * f * t + p)
    # an even harmonic and a far harmonic: on the zeros of the rectangular window's kernel
    return x + extra * np.cos(2 * math.pi * 1000.0 * t) + extra * np.sin(2 * math.pi * 3e5 * t)


def test_whole_periods_give_exact_amplitudes() -> None:
    rng = np.random.default_rng(1)
    amps = rng.uniform(0.1, 2.0, CARRIERS.size)
    ph = rng.uniform(-math.pi, math.pi, CARRIERS.size)
    x = _multisine(10_000, amps, ph, extra=3.0)
    s = demodulate(x, 2 * x, FS, CARRIERS, PERIOD)
    assert s.n_blocks == 5
    np.testing.assert_allclose(s.tx, np.broadcast_to(amps * np.exp(1j * ph), (5, 10)),
                               atol=1e-12)
    np.testing.assert_allclose(s.rx / s.tx, 2.0, rtol=1e-12)


def test_streaming_equals_batch_for_any_chunking() -> None:
    rng = np.random.default_rng(2)
    n = 23_456
    tx = rng.normal(size=n)
    rx = rng.normal(size=n)
    batch = demodulate(tx, rx, FS, CARRIERS, PERIOD, periods_per_block=3)
    demod = StreamingDemodulator(CARRIERS, FS, PERIOD, periods_per_block=3)
    parts = []
    pos = 0
    while pos < n:
        m = int(rng.choice([0, 1, 7, 1999, 2000, 6001, 9000]))
        parts.append(demod.push(tx[pos : pos + m], rx[pos : pos + m]))
        pos += m
    got = concatenate(parts)
    assert got.n_blocks == batch.n_blocks == n // 6000
    np.testing.assert_array_equal(got.block_start, batch.block_start)
    np.testing.assert_allclose(got.tx, batch.tx, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(got.rx, batch.rx, rtol=1e-13, atol=1e-15)
    assert demod.pending == n - 3 * 6000


def test_block_length_of_non_integer_periods() -> None:
    assert block_length(1 / 8170.0, FS) == 100_000  # 817 cycles
    assert block_length(PERIOD, FS, 4) == 8000
    with pytest.raises(ValueError, match="periods_per_block"):
        block_length(PERIOD, FS, 0)


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="whole cycles"):
        demodulate(np.zeros(4000), np.zeros(4000), FS, [700.0], PERIOD)
    with pytest.raises(ValueError, match="shorter than one block"):
        demodulate(np.zeros(100), np.zeros(100), FS, CARRIERS, PERIOD)
    with pytest.raises(ValueError, match="equal length"):
        demodulate(np.zeros(4000), np.zeros(3000), FS, CARRIERS, PERIOD)
    demod = StreamingDemodulator(CARRIERS, FS, PERIOD)
    with pytest.raises(ValueError, match="differ in length"):
        demod.push(np.zeros(3), np.zeros(4))


def test_air_reference_must_match_and_subtracts_the_residual() -> None:
    setup = ReceptionSetup()
    w = sinc_excitation()
    air = simulate_recording(setup, w, 0.02, rng=1)
    air2 = simulate_recording(setup, w, 0.02, rng=2)
    z = recording_spectrum(air2, air)
    # the reference reads the head's residual mutual inductance; air minus air leaves noise
    from sweepmap.multitone.reception import coil_model

    np.testing.assert_allclose(z.air_mutual_h[3:], coil_model(setup).residual_mutual_h,
                               rtol=1e-3)
    assert np.all(np.abs(z.mutual_h) < 1e-2 * np.abs(z.air_mutual_h))
    assert np.all(np.abs(z.mutual_h) < 6 * z.sd_h)
    tone = simulate_recording(setup, single_tone(), 0.1, rng=3)
    with pytest.raises(ValueError, match="does not match"):
        recording_spectrum(air, tone)
    s = demodulate(air.tx, air.rx, FS, CARRIERS[:3], PERIOD)
    s2 = demodulate(air.tx, air.rx, FS, CARRIERS, PERIOD)
    with pytest.raises(ValueError, match="other carriers"):
        object_spectrum(s, 1.0, 1.0, s2)


def test_the_basis_product_and_the_fft_give_the_same_amplitudes(monkeypatch) -> None:
    # GIVEN blocks of a noisy multisine with ten carriers
    from sweepmap.multitone import demodulate as dm

    rng = np.random.default_rng(4)
    amps = rng.uniform(0.1, 2.0, CARRIERS.size)
    ph = rng.uniform(-math.pi, math.pi, CARRIERS.size)
    x = _multisine(20_000, amps, ph, extra=1.0) + rng.normal(0.0, 0.1, 20_000)
    # WHEN they are projected onto the carriers' basis (the default for ten carriers) and,
    # with the limit set to zero, by one real FFT per block
    product = demodulate(x, x, FS, CARRIERS, PERIOD)
    monkeypatch.setattr(dm, "MAX_PROJECTION_CARRIERS", 0)
    fft = demodulate(x, x, FS, CARRIERS, PERIOD)
    # THEN both are the DFT at the carrier bins, to round-off
    np.testing.assert_allclose(product.tx, fft.tx, rtol=0, atol=1e-12)
    assert product.n_blocks == fft.n_blocks == 10
