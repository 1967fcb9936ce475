"""TX + RX records of a multi-tone measurement and their file format (docs/multitone.md).

A recording is one Parquet file with three columns and key-value metadata:

* ``time`` (float64, s) -- ``time0 + j / sample_rate``, strictly increasing at the stated rate;
* ``tx`` and ``rx`` -- the two ADC channels: the TX-current sense channel and the RX-coil
  channel. Integer columns are ADC counts (volts = counts * ``adc_lsb_v``), float columns are
  volts.
* metadata key ``sweepmap.multitone`` -- a JSON object (:data:`FORMAT` and the fields of
  :class:`Recording`): sample rate, the waveform's kind, parameters and carriers, the ADC scale
  (bits, full scale), the channel scales (TX transimpedance in V/A, RX gain in V/V), an
  optional path of the air-reference recording (relative to the file), and free ``info``
  (e.g. the simulated object).

The reader checks every field and names the file and the problem (:class:`RecordingError`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Format tag stored in the metadata.
FORMAT: Final = "sweepmap-multitone/1"
#: Lowest sample rate a recording may state [Hz] (the carriers are 0.5-10 kHz).
MIN_SAMPLE_RATE_HZ: Final = 1.0
#: Parquet key-value metadata key holding the JSON header.
METADATA_KEY: Final = b"sweepmap.multitone"
COLUMNS: Final = ("time", "tx", "rx")


class RecordingError(ValueError):
    """A multi-tone recording cannot be read or written; the message names file and problem."""


@dataclass(frozen=True)
class Recording:
    """Simultaneous TX and RX records of a periodic multi-tone excitation.

    Attributes
    ----------
    tx : (N,) float, V -- TX channel at the ADC (the sense-resistor voltage, amplified);
        TX current [A] = ``tx / tx_transimpedance_ohm``.
    rx : (N,) float, V -- RX channel at the ADC; RX coil EMF [V] = ``rx / rx_gain``.
    sample_rate_hz : float, Hz
    waveform_kind : str -- see :class:`sweepmap.multitone.waveform.Waveform`.
    waveform_params : dict -- its generating parameters.
    carriers_hz : (K,) float, Hz -- frequencies to demodulate.
    period_s : float, s -- period of the excitation (carriers are its harmonics).
    tx_transimpedance_ohm : float, V/A
    rx_gain : float, V/V
    adc_bits : int
    adc_full_scale_v : float, V -- the ADC reads ``[-full_scale, +full_scale)``.
    time0_s : float, s -- time of the first sample.
    air_reference : str or None -- path of the air-reference recording (relative to this one).
    info : dict -- free JSON-able description (simulated object, distance, seed, ...).
    """

    tx: FloatArray
    rx: FloatArray
    sample_rate_hz: float
    waveform_kind: str
    waveform_params: dict[str, float]
    carriers_hz: FloatArray
    period_s: float
    tx_transimpedance_ohm: float
    rx_gain: float
    adc_bits: int = 14
    adc_full_scale_v: float = 1.0
    time0_s: float = 0.0
    air_reference: str | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        problems = validate(self)
        if problems:
            raise RecordingError("invalid recording: " + "; ".join(problems))

    @property
    def n_samples(self) -> int:
        """Samples per channel."""
        return int(self.tx.size)

    @property
    def duration_s(self) -> float:
        """Length of the record [s]."""
        return self.tx.size / self.sample_rate_hz

    @property
    def adc_lsb_v(self) -> float:
        """One ADC count [V]: ``2 full_scale / 2^bits``."""
        return 2.0 * self.adc_full_scale_v / 2.0**self.adc_bits

    @property
    def time(self) -> FloatArray:
        """(N,) sample times [s]."""
        return self.time0_s + np.arange(self.tx.size) / self.sample_rate_hz


def validate(rec: Recording) -> list[str]:
    """Everything wrong with a recording's fields (empty when it is valid)."""
    out: list[str] = []
    tx, rx = np.asarray(rec.tx), np.asarray(rec.rx)
    if tx.ndim != 1 or rx.ndim != 1 or tx.shape != rx.shape:
        out.append(f"tx and rx must be 1-D of equal length, got {tx.shape} and {rx.shape}")
    elif tx.size == 0:
        out.append("the record is empty")
    elif not (np.all(np.isfinite(tx)) and np.all(np.isfinite(rx))):
        out.append("tx or rx holds NaN or infinite samples")
    for name in ("sample_rate_hz", "period_s", "tx_transimpedance_ohm", "rx_gain",
                 "adc_full_scale_v"):
        v = getattr(rec, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            out.append(f"{name} must be a positive number, got {v!r}")
    if not (isinstance(rec.adc_bits, int) and 2 <= rec.adc_bits <= 32):
        out.append(f"adc_bits must be an integer in 2..32, got {rec.adc_bits!r}")
    c = np.asarray(rec.carriers_hz, dtype=float)
    if c.ndim != 1 or c.size == 0 or np.any(~np.isfinite(c)) or np.any(c <= 0):
        out.append("carriers_hz must be a non-empty list of positive frequencies")
    elif not out:
        h = c * rec.period_s
        if np.any(np.abs(h - np.rint(h)) > 1e-6):
            out.append("carriers_hz must be harmonics of 1 / period_s")
        if np.any(c >= rec.sample_rate_hz / 2):
            out.append("carriers_hz must be below half the sample rate")
    return out


def _header(rec: Recording) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "sample_rate_hz": rec.sample_rate_hz,
        "time0_s": rec.time0_s,
        "waveform": {
            "kind": rec.waveform_kind,
            "params": dict(rec.waveform_params),
            "carriers_hz": [float(f) for f in rec.carriers_hz],
            "period_s": rec.period_s,
        },
        "adc": {"bits": rec.adc_bits, "full_scale_v": rec.adc_full_scale_v},
        "tx_transimpedance_ohm": rec.tx_transimpedance_ohm,
        "rx_gain": rec.rx_gain,
        "air_reference": rec.air_reference,
        "info": rec.info,
    }


def write_recording(rec: Recording, path: str | Path, as_counts: bool = True) -> Path:
    """Write a recording as a Parquet file (columns time, tx, rx; JSON header in metadata).

    Parameters
    ----------
    rec : Recording
    path : str or Path -- the ``.parquet`` file to write (parent directories are made).
    as_counts : bool -- store tx and rx as int16/int32 ADC counts (exact for values on the
        ADC grid, as a simulated or real ADC gives them); False stores float64 volts.

    Returns
    -------
    Path written.
    """
    path = Path(path)
    if path.suffix != ".parquet":
        raise RecordingError(f"{path}: a recording is a .parquet file")
    lsb = rec.adc_lsb_v
    cols: dict[str, Any] = {"time": pa.array(rec.time, pa.float64())}
    for name in ("tx", "rx"):
        x = np.asarray(getattr(rec, name), dtype=float)
        if as_counts:
            counts = np.rint(x / lsb)
            if np.max(np.abs(x - counts * lsb), initial=0.0) > 1e-6 * lsb:
                raise RecordingError(
                    f"{path}: {name} is not on the ADC grid of {lsb:.6g} V; "
                    "write it with as_counts=False"
                )
            dtype = np.int16 if rec.adc_bits <= 16 else np.int32
            cols[name] = pa.array(counts.astype(dtype))
        else:
            cols[name] = pa.array(x, pa.float64())
    table = pa.table(cols)
    meta = {METADATA_KEY: json.dumps(_header(rec)).encode()}
    table = table.replace_schema_metadata(meta)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)
    return path


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by :func:`write_recording` (or any tool following the format).

    Raises
    ------
    RecordingError -- missing file, not Parquet, missing columns or header fields, a time column
        that does not match the sample rate, non-finite samples; the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording file")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise RecordingError(f"{path}: not a readable Parquet file ({exc})") from None
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise RecordingError(
            f"{path}: missing column(s) {', '.join(missing)}; a recording has time, tx, rx"
        )
    meta = table.schema.metadata or {}
    if METADATA_KEY not in meta:
        raise RecordingError(
            f"{path}: no {METADATA_KEY.decode()!r} metadata (sample rate, waveform, ADC scale)"
        )
    try:
        head = json.loads(meta[METADATA_KEY])
    except json.JSONDecodeError as exc:
        raise RecordingError(f"{path}: the metadata is not JSON ({exc})") from None
    if not isinstance(head, dict):
        raise RecordingError(f"{path}: the metadata is not a JSON object")
    if head.get("format") != FORMAT:
        raise RecordingError(f"{path}: format {head.get('format')!r}, expected {FORMAT!r}")
    try:
        kwargs = _parse_header(head)
    except (KeyError, TypeError, ValueError) as exc:
        text = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
        raise RecordingError(f"{path}: metadata field missing or malformed: {text}") from None
    fs, bits, full_scale = kwargs["sample_rate_hz"], kwargs["adc_bits"], kwargs["adc_full_scale_v"]
    if not (fs > 0 and full_scale > 0):
        raise RecordingError(f"{path}: sample_rate_hz and adc full_scale_v must be positive")
    if not (math.isfinite(fs) and fs >= MIN_SAMPLE_RATE_HZ):
        # a denormal rate overflows every time computed from it
        raise RecordingError(
            f"{path}: sample_rate_hz {fs!r} is not a finite rate of at least "
            f"{MIN_SAMPLE_RATE_HZ:g} Hz"
        )
    lsb = 2.0 * full_scale / 2.0**bits
    if not (lsb > 0 and math.isfinite(lsb)):
        raise RecordingError(f"{path}: the ADC scale 2 full_scale / 2^bits = {lsb!r} V is unusable")
    chans = {}
    for name in ("tx", "rx"):
        col = table.column(name)
        x = col.to_numpy()
        if pa.types.is_integer(col.type):
            chans[name] = x.astype(float) * lsb
        elif pa.types.is_floating(col.type):
            chans[name] = x.astype(float)
        else:
            raise RecordingError(f"{path}: column {name} has type {col.type}, not numeric")
    time_col = table.column("time")
    if not (pa.types.is_integer(time_col.type) or pa.types.is_floating(time_col.type)):
        raise RecordingError(f"{path}: column time has type {time_col.type}, not numeric")
    t = time_col.to_numpy().astype(float)
    if t.size > 1:
        dt = np.diff(t)
        if not np.all(np.isfinite(t)) or np.any(dt <= 0):
            raise RecordingError(f"{path}: time must be finite and strictly increasing")
        expect = np.arange(t.size) / fs
        if np.max(np.abs((t - t[0]) - expect)) > 0.01 / fs + 1e-9 * t.size / fs:
            raise RecordingError(
                f"{path}: time does not follow the sample rate {fs} Hz (gaps or jitter); "
                "a recording must be uniformly sampled"
            )
    if t.size:
        kwargs["time0_s"] = float(t[0])
    try:
        return Recording(tx=chans["tx"], rx=chans["rx"], **kwargs)
    except RecordingError as exc:
        raise RecordingError(f"{path}: {exc}") from None


def _number(obj: dict[str, Any], key: str, default: float | None = None) -> float:
    """``obj[key]`` as a finite float; TypeError/ValueError/KeyError naming ``key``."""
    if key not in obj and default is not None:
        return default
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{key} = {str(value)[:40]!r} is not a number")
    if isinstance(value, int) and abs(value) > 2**63:
        raise ValueError(f"{key} is too large")
    if not math.isfinite(value):
        raise ValueError(f"{key} = {value!r} is not finite")
    return float(value)


def _table(obj: dict[str, Any], key: str) -> dict[str, Any]:
    value = obj[key]
    if not isinstance(value, dict):
        raise TypeError(f"{key} is not a JSON object")
    return value


def _parse_header(head: dict[str, Any]) -> dict[str, Any]:
    """The :class:`Recording` fields of the JSON header, each checked for its type."""
    wf, adc = _table(head, "waveform"), _table(head, "adc")
    bits = adc["bits"]
    if isinstance(bits, bool) or not isinstance(bits, int) or not 2 <= bits <= 32:
        raise ValueError(f"adc_bits must be an integer in 2..32, got {str(bits)[:40]!r}")
    carriers = wf["carriers_hz"]
    if not isinstance(carriers, list):
        raise TypeError("carriers_hz is not a list")
    params = wf.get("params", {})
    if not isinstance(params, dict):
        raise TypeError("waveform params is not a JSON object")
    if not isinstance(wf["kind"], str):
        raise TypeError("waveform kind is not a string")
    air = head.get("air_reference")
    if air is not None and not isinstance(air, str):
        raise TypeError("air_reference is not a string")
    info = head.get("info") or {}
    if not isinstance(info, dict):
        raise TypeError("info is not a JSON object")
    return {
        "sample_rate_hz": _number(head, "sample_rate_hz"),
        "waveform_kind": wf["kind"],
        "waveform_params": dict(params),
        "carriers_hz": np.asarray([_number({"carriers_hz": c}, "carriers_hz") for c in carriers]),
        "period_s": _number(wf, "period_s"),
        "tx_transimpedance_ohm": _number(head, "tx_transimpedance_ohm"),
        "rx_gain": _number(head, "rx_gain"),
        "adc_bits": bits,
        "adc_full_scale_v": _number(adc, "full_scale_v"),
        "time0_s": _number(head, "time0_s", 0.0),
        "air_reference": air,
        "info": dict(info),
    }


def resolve_air_reference(rec: Recording, path: str | Path) -> Path | None:
    """Path of the air reference a recording names (relative to its file), or None."""
    if not rec.air_reference:
        return None
    p = Path(rec.air_reference)
    return p if p.is_absolute() else Path(path).parent / p
