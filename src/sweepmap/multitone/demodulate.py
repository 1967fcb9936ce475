"""Demodulation of TX and RX records into amplitude and phase per carrier, and calibration.

Each block of whole excitation periods (``n`` samples) is projected onto the carriers,
``A_k = (2 / n) sum_j x_j exp(-i omega_k t_j)`` with ``t_j = j / f_s`` counted from the block's
first sample: the DFT at the carrier bins (what Goertzel's recursion computes for one bin).
With few carriers it is one matrix product of the blocks with the carriers' cosines and sines
(``(B, n) @ (n, 2K)``, the basis built once per block length); with many, one real FFT per
block (``scipy.fft.rfft``), whose cost does not grow with the carriers. Both give the same
numbers to round-off (tested). Window: the
carriers are harmonics of ``1 / (n / f_s)``, so over whole periods the rectangular window is
exact -- the other harmonics fall on the zeros of its kernel and nothing leaks; a taper would
only widen the noise bandwidth. Blocks start at whole multiples of the block length from the
first sample, so every block refers its phases to the same point of the period.

Calibration (air reference). With ``H = RX / TX`` per carrier (the ADC channels), the TX
transimpedance ``T`` [V/A] and the RX gain ``G`` [V/V], the TX-RX mutual inductance at the
carrier is ``M = i T H / (omega G)`` (``EMF = -i omega M I``). A recording without an object
gives the head's own residual ``M_air``; the object spectrum is

    Z(f) = i T / (omega G) (H(f) - H_air(f))      [H],

the object-induced mutual inductance ``mu0 h_R . M(f) . h_T``: its phase is the phase of the
object's polarisability (a sphere below the head's sensitive zone), with the convention of
``sweepmap.conventions``: ``Im Z <= 0``, a permeable object near 0 deg, a good conductor near
-180 deg.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import scipy.fft
from numpy.typing import ArrayLike, NDArray

from sweepmap.multitone.recording import Recording

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class CarrierSpectra:
    """Complex amplitudes of the TX and RX channels per block and carrier.

    Attributes
    ----------
    frequency_hz : (K,) float, Hz
    tx, rx : (B, K) complex, V -- ``x(t) = Re(A exp(i omega t))`` over each block, ``t`` from
        the record's first sample.
    block_start : (B,) int -- first sample of each block.
    block_samples : int -- samples per block (whole periods).
    sample_rate_hz : float, Hz
    """

    frequency_hz: FloatArray
    tx: ComplexArray
    rx: ComplexArray
    block_start: NDArray[np.int64]
    block_samples: int
    sample_rate_hz: float

    @property
    def n_blocks(self) -> int:
        """Number of blocks B."""
        return int(self.tx.shape[0])


@dataclass(frozen=True)
class ObjectSpectrum:
    """A calibrated object spectrum (:func:`object_spectrum`).

    Attributes
    ----------
    frequency_hz : (K,) float, Hz
    mutual_h : (K,) complex, H -- ``Z(f)``, the object-induced TX-RX mutual inductance (or the
        absolute one, ``calibrated`` False, when no air reference was given).
    sd_h : (K,) float, H -- standard error of each of ``Re Z`` and ``Im Z`` from the scatter of
        the blocks (NaN with a single block).
    air_mutual_h : (K,) complex, H -- the reference's mutual inductance (zeros without one).
    calibrated : bool -- an air reference was subtracted.
    n_blocks : int -- blocks averaged in the measurement.
    """

    frequency_hz: FloatArray
    mutual_h: ComplexArray
    sd_h: FloatArray
    air_mutual_h: ComplexArray
    calibrated: bool
    n_blocks: int

    @property
    def amplitude_h(self) -> FloatArray:
        """``|Z|`` [H]."""
        return np.abs(self.mutual_h)

    @property
    def phase(self) -> FloatArray:
        """``arg Z`` [rad], in ``(-pi, pi]``."""
        return np.angle(self.mutual_h)

    @property
    def snr(self) -> FloatArray:
        """``|Z| / sd`` per carrier."""
        return np.asarray(self.amplitude_h / self.sd_h)


def block_length(period_s: float, sample_rate_hz: float, periods_per_block: int = 1) -> int:
    """Samples in a block of whole periods, the fewest whole periods that are whole samples.

    Parameters
    ----------
    period_s : float, s
    sample_rate_hz : float, Hz
    periods_per_block : int -- at least this many periods (rounded up to a multiple of the
        shortest whole-sample run of periods).
    """
    if not (math.isfinite(period_s) and period_s > 0 and sample_rate_hz > 0):
        raise ValueError(f"period {period_s} s and rate {sample_rate_hz} Hz must be positive")
    if not (isinstance(periods_per_block, int | np.integer) and periods_per_block >= 1):
        raise ValueError(f"periods_per_block must be a positive integer, got {periods_per_block}")
    per = Fraction(period_s * sample_rate_hz).limit_denominator(10_000)
    if abs(float(per) - period_s * sample_rate_hz) > 1e-6 * float(per):
        raise ValueError(
            f"{period_s * sample_rate_hz:.9g} samples per period: no whole-sample run of "
            "periods within 10000 periods"
        )
    q = per.denominator  # periods in the shortest whole-sample run
    periods = q * math.ceil(periods_per_block / q)
    return int(per * periods)


def carrier_bins(frequency_hz: ArrayLike, block_samples: int, sample_rate_hz: float
                 ) -> NDArray[np.int64]:
    """DFT bin of each carrier in a block of ``block_samples`` (its whole cycles per block).

    Raises ValueError when a carrier does not complete a whole number of cycles in the block
    or lies outside ``(0, sample_rate / 2)``.
    """
    f = np.asarray(frequency_hz, dtype=float).ravel()
    n = int(block_samples)
    cycles = f * n / sample_rate_hz
    if np.any(np.abs(cycles - np.rint(cycles)) > 1e-6):
        raise ValueError(
            "carriers must complete whole cycles in a block; they are not harmonics of the "
            f"block ({n} samples at {sample_rate_hz} Hz)"
        )
    if f.size == 0 or np.any(f <= 0) or np.any(f >= sample_rate_hz / 2):
        raise ValueError("carriers must lie in (0, sample_rate / 2)")
    return np.rint(cycles).astype(np.int64)


#: Up to this many carriers the projection onto the carriers' basis is used, above it one
#: real FFT per block. Measured on one core (1000 blocks of 2000 samples, medians of 9, on
#: 2026-12-25): the product took 0.53 of the FFT's time with 10 carriers, 0.82 with 20,
#: 1.08 with 30 and 1.33 with 40.
MAX_PROJECTION_CARRIERS = 24

#: The basis of a block is at most this many float64 values (n x 2K; 16 MB).
_MAX_BASIS_VALUES = 2_000_000


@functools.lru_cache(maxsize=8)
def _basis(n: int, bins: tuple[int, ...]) -> FloatArray:
    """(n, 2K) float: ``(2 / n) cos`` and ``-(2 / n) sin`` of ``2 pi k j / n`` for each bin
    ``k`` (the angle from ``k j mod n`` in integers, exact for any block length)."""
    j = np.arange(n, dtype=np.int64)[:, None]
    angle = (2.0 * math.pi / n) * ((j * np.asarray(bins, dtype=np.int64)[None, :]) % n)
    out = np.concatenate([np.cos(angle), -np.sin(angle)], axis=1) * (2.0 / n)
    out.setflags(write=False)
    return out


def _project(blocks: FloatArray, bins: NDArray[np.int64]) -> ComplexArray:
    """(B, K) complex amplitudes of (B, n) blocks at the carrier bins."""
    n, k = blocks.shape[1], bins.size
    if k <= MAX_PROJECTION_CARRIERS and 2 * k * n <= _MAX_BASIS_VALUES:
        prod = blocks @ _basis(n, tuple(int(v) for v in bins))
        return np.asarray(prod[:, :k] + 1j * prod[:, k:])
    # one real FFT per block on one core (pocketfft, workers=1)
    spec = scipy.fft.rfft(blocks, axis=1, workers=1)
    out: ComplexArray = spec[:, bins] * (2.0 / n)
    return out


def demodulate(
    tx: ArrayLike,
    rx: ArrayLike,
    sample_rate_hz: float,
    carriers_hz: ArrayLike,
    period_s: float,
    periods_per_block: int = 1,
) -> CarrierSpectra:
    """Amplitude and phase of TX and RX at each carrier, per block of whole periods (batch).

    A trailing part shorter than a block is left out (see :class:`StreamingDemodulator` for
    data that arrives in pieces; both give the same blocks).

    Parameters
    ----------
    tx, rx : (N,) float, V
    sample_rate_hz : float, Hz
    carriers_hz : (K,) float, Hz -- harmonics of ``1 / period_s``.
    period_s : float, s
    periods_per_block : int

    Returns
    -------
    CarrierSpectra
    """
    x = np.asarray(tx, dtype=float)
    y = np.asarray(rx, dtype=float)
    if x.ndim != 1 or x.shape != y.shape:
        raise ValueError(f"tx and rx must be 1-D of equal length, got {x.shape} and {y.shape}")
    n = block_length(period_s, sample_rate_hz, periods_per_block)
    bins = carrier_bins(carriers_hz, n, sample_rate_hz)
    b = x.size // n
    if b == 0:
        raise ValueError(
            f"the record ({x.size} samples) is shorter than one block of whole periods ({n})"
        )
    a_tx = _project(x[: b * n].reshape(b, n), bins)
    a_rx = _project(y[: b * n].reshape(b, n), bins)
    return CarrierSpectra(
        frequency_hz=np.asarray(carriers_hz, dtype=float).ravel().copy(),
        tx=a_tx,
        rx=a_rx,
        block_start=np.arange(b, dtype=np.int64) * n,
        block_samples=n,
        sample_rate_hz=float(sample_rate_hz),
    )


def demodulate_recording(rec: Recording, periods_per_block: int = 1) -> CarrierSpectra:
    """:func:`demodulate` of a :class:`Recording` at its carriers."""
    return demodulate(
        rec.tx, rec.rx, rec.sample_rate_hz, rec.carriers_hz, rec.period_s, periods_per_block
    )


class StreamingDemodulator:
    """Demodulate TX + RX data arriving in chunks of any length, one spectrum per block.

    Blocks are counted from the first sample pushed, exactly as :func:`demodulate` counts them
    from the record's start, so the concatenated output of all pushes equals the batch result
    on the concatenated input (tested).

    Parameters
    ----------
    carriers_hz : (K,) float, Hz
    sample_rate_hz : float, Hz
    period_s : float, s
    periods_per_block : int

    Examples
    --------
    >>> demod = StreamingDemodulator([500.0, 1500.0], 1e6, 2e-3)
    >>> out = demod.push(np.zeros(3000), np.zeros(3000))  # one 2000-sample block complete
    >>> out.n_blocks, demod.pending
    (1, 1000)
    """

    def __init__(
        self,
        carriers_hz: ArrayLike,
        sample_rate_hz: float,
        period_s: float,
        periods_per_block: int = 1,
    ) -> None:
        self.carriers_hz = np.asarray(carriers_hz, dtype=float).ravel().copy()
        self.sample_rate_hz = float(sample_rate_hz)
        self.period_s = float(period_s)
        self.periods_per_block = periods_per_block
        self.block_samples = block_length(period_s, sample_rate_hz, periods_per_block)
        self._bins = carrier_bins(self.carriers_hz, self.block_samples, self.sample_rate_hz)
        self._buf = np.empty((2, self.block_samples))
        self._fill = 0
        self._blocks_done = 0

    @property
    def pending(self) -> int:
        """Samples held for the next, incomplete block."""
        return self._fill

    def reset(self) -> None:
        """Forget the pending samples and restart the block count."""
        self._fill = 0
        self._blocks_done = 0

    def push(self, tx_chunk: ArrayLike, rx_chunk: ArrayLike) -> CarrierSpectra:
        """Add simultaneous TX and RX samples; return the spectra of the blocks completed.

        Parameters
        ----------
        tx_chunk, rx_chunk : (m,) float, V -- any length ``m >= 0``, equal for both.

        Returns
        -------
        CarrierSpectra -- with zero or more blocks.
        """
        x = np.asarray(tx_chunk, dtype=float).ravel()
        y = np.asarray(rx_chunk, dtype=float).ravel()
        if x.shape != y.shape:
            raise ValueError(f"tx and rx chunks differ in length: {x.size} and {y.size}")
        n = self.block_samples
        k = self.carriers_hz.size
        fill = self._fill
        b = (fill + x.size) // n  # blocks completed by this chunk
        if b:
            # pending samples and the chunk's whole blocks in one (2, b, n) array: one FFT call
            blocks = np.empty((2, b, n))
            flat = blocks.reshape(2, b * n)
            flat[:, :fill] = self._buf[:, :fill]
            used = b * n - fill
            flat[0, fill:] = x[:used]
            flat[1, fill:] = y[:used]
            amps = _project(blocks.reshape(2 * b, n), self._bins)
            a_tx, a_rx = amps[:b], amps[b:]
            rest = x.size - used
            self._buf[0, :rest] = x[used:]
            self._buf[1, :rest] = y[used:]
            self._fill = rest
        else:
            self._buf[0, fill : fill + x.size] = x
            self._buf[1, fill : fill + x.size] = y
            self._fill = fill + x.size
            a_tx = np.zeros((0, k), complex)
            a_rx = np.zeros((0, k), complex)
        first = self._blocks_done
        self._blocks_done += a_tx.shape[0]
        return CarrierSpectra(
            frequency_hz=self.carriers_hz.copy(),
            tx=a_tx,
            rx=a_rx,
            block_start=np.arange(first, self._blocks_done, dtype=np.int64) * n,
            block_samples=n,
            sample_rate_hz=self.sample_rate_hz,
        )


def concatenate(parts: list[CarrierSpectra]) -> CarrierSpectra:
    """Join the outputs of successive :meth:`StreamingDemodulator.push` calls."""
    if not parts:
        raise ValueError("nothing to concatenate")
    p0 = parts[0]
    return CarrierSpectra(
        frequency_hz=p0.frequency_hz,
        tx=np.vstack([p.tx for p in parts]),
        rx=np.vstack([p.rx for p in parts]),
        block_start=np.concatenate([p.block_start for p in parts]),
        block_samples=p0.block_samples,
        sample_rate_hz=p0.sample_rate_hz,
    )


def _mutual(spectra: CarrierSpectra, tx_transimpedance_ohm: float, rx_gain: float
            ) -> tuple[ComplexArray, ComplexArray]:
    """Mean mutual inductance per carrier and per block, ``i T H / (omega G)`` [H]."""
    if spectra.n_blocks == 0:
        raise ValueError("no complete block of whole periods to calibrate")
    if np.any(np.abs(spectra.tx).mean(axis=0) == 0):
        raise ValueError("the TX channel is zero at a carrier: no excitation recorded there")
    omega = 2.0 * math.pi * spectra.frequency_hz
    k = 1j * tx_transimpedance_ohm / (omega * rx_gain)
    mean = k * spectra.rx.mean(axis=0) / spectra.tx.mean(axis=0)
    per_block = k * spectra.rx / spectra.tx
    return mean, per_block


def object_spectrum(
    spectra: CarrierSpectra,
    tx_transimpedance_ohm: float,
    rx_gain: float,
    air: CarrierSpectra | None = None,
    air_tx_transimpedance_ohm: float | None = None,
    air_rx_gain: float | None = None,
) -> ObjectSpectrum:
    """Calibrated object spectrum ``Z(f) = i T / (omega G) (H - H_air)`` [H] (module doc).

    The average over blocks is the ratio of the mean RX and TX amplitudes (the DFT of the
    whole record); the standard error comes from the block-to-block scatter of ``M``.

    Parameters
    ----------
    spectra : CarrierSpectra -- the measurement with the object.
    tx_transimpedance_ohm, rx_gain : float -- its channel scales.
    air : CarrierSpectra, optional -- the air reference (same carriers).
    air_tx_transimpedance_ohm, air_rx_gain : float, optional -- its scales (default: the
        measurement's).
    """
    m, m_b = _mutual(spectra, tx_transimpedance_ohm, rx_gain)
    b = spectra.n_blocks
    var = (np.var(m_b.real, axis=0, ddof=1) + np.var(m_b.imag, axis=0, ddof=1)) / (2 * b) \
        if b > 1 else np.full(m.shape, np.nan)
    m_air = np.zeros_like(m)
    if air is not None:
        if air.frequency_hz.shape != spectra.frequency_hz.shape or not np.allclose(
            air.frequency_hz, spectra.frequency_hz
        ):
            raise ValueError(
                "the air reference has other carriers "
                f"({air.frequency_hz.tolist()} Hz) than the measurement "
                f"({spectra.frequency_hz.tolist()} Hz)"
            )
        m_air, a_b = _mutual(
            air,
            tx_transimpedance_ohm if air_tx_transimpedance_ohm is None
            else air_tx_transimpedance_ohm,
            rx_gain if air_rx_gain is None else air_rx_gain,
        )
        if air.n_blocks > 1:
            var = var + (np.var(a_b.real, axis=0, ddof=1) + np.var(a_b.imag, axis=0, ddof=1)) \
                / (2 * air.n_blocks)
    return ObjectSpectrum(
        frequency_hz=spectra.frequency_hz.copy(),
        mutual_h=m - m_air,
        sd_h=np.sqrt(var),
        air_mutual_h=m_air,
        calibrated=air is not None,
        n_blocks=b,
    )


def recording_spectrum(
    rec: Recording, air: Recording | None = None, periods_per_block: int = 1
) -> ObjectSpectrum:
    """Demodulate a recording (and its air reference) and calibrate: :func:`object_spectrum`.

    Raises
    ------
    ValueError -- the air reference differs in carriers, period or sample rate.
    """
    s = demodulate_recording(rec, periods_per_block)
    a = None
    if air is not None:
        if abs(air.sample_rate_hz - rec.sample_rate_hz) > 1e-9 * rec.sample_rate_hz or abs(
            air.period_s - rec.period_s
        ) > 1e-12:
            raise ValueError(
                f"the air reference ({air.sample_rate_hz} Hz, period {air.period_s} s) does "
                f"not match the recording ({rec.sample_rate_hz} Hz, period {rec.period_s} s)"
            )
        a = demodulate_recording(air, periods_per_block)
    return object_spectrum(
        s, rec.tx_transimpedance_ohm, rec.rx_gain, a,
        None if air is None else air.tx_transimpedance_ohm,
        None if air is None else air.rx_gain,
    )
