"""The calibration file: TOML, versioned (``format = "sweepmap-calibration/1"``).

Top-level keys: format, sensor, created, source, raw_units. Tables: [accelerometer],
[gyroscope], [magnetometer] (each: method, units, reference, static_intervals, iterations,
rmse_before, rmse_after, bias, bias_sd, scale, scale_sd, misalignment_deg,
misalignment_sd_deg, alignment), [noise] (noise densities and bias instabilities per axis,
SI) and [inclinometer]. Angles in degrees in the file, radians inside. See
docs/calibration.md.
"""

from __future__ import annotations

import datetime as dt
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from sweepmap.calibration.model import (
    Calibration,
    InclinometerCorrection,
    NoiseParameters,
    TriadCalibration,
)
from sweepmap.io.tomlvalues import is_number as _is_number
from sweepmap.io.tomlvalues import short as _short

CALIBRATION_FORMAT = "sweepmap-calibration/1"
TRIADS = ("accelerometer", "gyroscope", "magnetometer")
_NOISE_KEYS = (
    "acc_noise_density",
    "acc_bias_instability",
    "gyro_noise_density",
    "gyro_bias_instability",
    "mag_noise_density",
    "acc_bias_drift_sd",
    "acc_bias_drift_tau_s",
    "gyro_bias_drift_sd",
    "gyro_bias_drift_tau_s",
)
#: Optional in the file: the magnetometer's noise, and the drift model (format 1 files written
#: before it was added have none).
_NOISE_OPTIONAL = frozenset(
    {
        "mag_noise_density",
        "acc_bias_drift_sd",
        "acc_bias_drift_tau_s",
        "gyro_bias_drift_sd",
        "gyro_bias_drift_tau_s",
    }
)
_INCL_KEYS = ("pitch_transfer", "roll_transfer", "pitch_cross_axis", "roll_cross_axis")


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; the message names the file and the key."""


def _list(values: np.ndarray) -> list[float]:
    return [float(v) for v in np.ravel(values)]


def _triad_table(t: TriadCalibration) -> dict[str, Any]:
    return {
        "method": t.method,
        "units": t.units,
        "reference": float(t.reference),
        "static_intervals": int(t.static_intervals),
        "iterations": int(t.iterations),
        "rmse_before": float(t.rmse_before),
        "rmse_after": float(t.rmse_after),
        "bias": _list(t.bias),
        "bias_sd": _list(t.bias_sd),
        "scale": _list(t.scale),
        "scale_sd": _list(t.scale_sd),
        "misalignment_deg": _list(np.degrees(t.misalignment)),
        "misalignment_sd_deg": _list(np.degrees(t.misalignment_sd)),
        "alignment": _list(t.alignment),
    }


def calibration_document(cal: Calibration) -> dict[str, Any]:
    """The TOML document (a dict) of a calibration."""
    doc: dict[str, Any] = {
        "format": CALIBRATION_FORMAT,
        "sensor": cal.sensor,
        "created": cal.created,
        "source": cal.source,
        "raw_units": cal.raw_units,
    }
    for name in TRIADS:
        triad = getattr(cal, name)
        if triad is not None:
            doc[name] = _triad_table(triad)
    if cal.noise is not None:
        doc["noise"] = {k: _list(getattr(cal.noise, k)) for k in _NOISE_KEYS}
        doc["noise"]["duration_s"] = float(cal.noise.duration_s)
    if cal.inclinometer is not None:
        doc["inclinometer"] = {k: _list(getattr(cal.inclinometer, k)) for k in _INCL_KEYS}
        doc["inclinometer"]["rmse_before"] = float(cal.inclinometer.rmse_before)
        doc["inclinometer"]["rmse_after"] = float(cal.inclinometer.rmse_after)
    return doc


def write_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write ``cal`` as TOML to ``path`` (created or replaced); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "# sweepmap sensor calibration; angles in degrees, everything else SI\n"
    path.write_text(text + tomli_w.dumps(calibration_document(cal)))
    return path


#: Keys of the tables (anything else is a typo and an error, as at the top level).
_TRIAD_KEYS = frozenset(_triad_table(TriadCalibration(np.zeros(3), np.ones(3), np.zeros(3), "")))
_NOISE_TABLE_KEYS = frozenset({*_NOISE_KEYS, "duration_s"})
_INCL_TABLE_KEYS = frozenset({*_INCL_KEYS, "rmse_before", "rmse_after"})


class _Reader:
    """Typed access to the document; every problem is a CalibrationFileError naming the key.

    NaN is accepted only where the writer writes it for "unknown" (``nan_ok``: uncertainties,
    noise figures, RMSEs, the reference); infinity never.
    """

    def __init__(self, label: str) -> None:
        self.label = label

    def fail(self, key: str, message: str) -> CalibrationFileError:
        return CalibrationFileError(f"{self.label}: {key}: {message}")

    def table(self, doc: dict[str, Any], section: str, known: frozenset[str]) -> dict[str, Any]:
        value = doc[section]
        if not isinstance(value, dict):
            raise self.fail(f"[{section}]", f"must be a table, not {_short(value)}")
        unknown = sorted(set(value) - known)
        if unknown:
            raise self.fail(f"[{section}] {', '.join(unknown)}", "unknown key(s)")
        return value

    def vector(
        self,
        table: dict[str, Any],
        section: str,
        key: str,
        n: int,
        required: bool = True,
        nan_ok: bool = False,
    ) -> np.ndarray:
        if key not in table:
            if required:
                raise self.fail(f"[{section}] {key}", "missing")
            return np.full(n, np.nan)
        value = table[key]
        if not isinstance(value, list) or not all(_is_number(v) for v in value):
            raise self.fail(f"[{section}] {key}", f"{_short(value)} is not a list of numbers")
        if len(value) != n:
            raise self.fail(f"[{section}] {key}", f"needs {n} numbers, has {len(value)}")
        arr = np.asarray([float(v) for v in value], dtype=float)
        if np.any(np.isinf(arr)) or (not nan_ok and np.any(np.isnan(arr))):
            raise self.fail(
                f"[{section}] {key}", "must be finite" + (" (nan = unknown)" if nan_ok else "")
            )
        return arr

    def number(
        self,
        table: dict[str, Any],
        section: str,
        key: str,
        default: float | None = None,
        nan_ok: bool = False,
    ) -> float:
        if key not in table:
            if default is None:
                raise self.fail(f"[{section}] {key}", "missing")
            return default
        value = table[key]
        if not _is_number(value):
            raise self.fail(f"[{section}] {key}", f"{_short(value)} is not a number")
        x = float(value)
        if math.isinf(x) or (not nan_ok and math.isnan(x)):
            raise self.fail(f"[{section}] {key}", f"{x!r} is not a finite number")
        return x

    def count(self, table: dict[str, Any], section: str, key: str, default: int | None) -> int:
        if key not in table:
            if default is None:
                raise self.fail(f"[{section}] {key}", "missing")
            return default
        value = table[key]
        if not _is_number(value) or not isinstance(value, int) or value < 0:
            raise self.fail(f"[{section}] {key}", f"{_short(value)} is not a whole number >= 0")
        return value

    def string(self, table: dict[str, Any], where: str, key: str) -> str:
        value = table.get(key, "")
        if not isinstance(value, str):
            raise self.fail(f"{where}{key}", f"{_short(value)} is not a string")
        return value

    def triad(self, doc: dict[str, Any], section: str) -> TriadCalibration:
        table = self.table(doc, section, _TRIAD_KEYS)
        scale = self.vector(table, section, "scale", 3)
        if np.any(scale == 0):
            raise self.fail(f"[{section}] scale", "must be finite and non-zero")
        bias = self.vector(table, section, "bias", 3)
        mis = np.radians(self.vector(table, section, "misalignment_deg", 3))
        align = self.vector(table, section, "alignment", 4, required=False)
        if "alignment" not in table:
            align = np.array([1.0, 0.0, 0.0, 0.0])
        with np.errstate(over="ignore"):  # [1e308, ...] is not a unit quaternion either
            norm = float(np.linalg.norm(align))
        if abs(norm - 1.0) > 1e-6:
            raise self.fail(f"[{section}] alignment", "is not a unit quaternion")
        triad = TriadCalibration(
            bias=bias,
            scale=scale,
            misalignment=mis,
            units=self.string(table, f"[{section}] ", "units"),
            bias_sd=self.vector(table, section, "bias_sd", 3, required=False, nan_ok=True),
            scale_sd=self.vector(table, section, "scale_sd", 3, required=False, nan_ok=True),
            misalignment_sd=np.radians(
                self.vector(table, section, "misalignment_sd_deg", 3, required=False, nan_ok=True)
            ),
            static_intervals=self.count(table, section, "static_intervals", None),
            rmse_before=self.number(table, section, "rmse_before", nan_ok=True),
            rmse_after=self.number(table, section, "rmse_after", nan_ok=True),
            method=self.string(table, f"[{section}] ", "method"),
            iterations=self.count(table, section, "iterations", 0),
            reference=self.number(table, section, "reference", math.nan, nan_ok=True),
            alignment=align,
        )
        with np.errstate(all="ignore"):
            finite = bool(np.all(np.isfinite(triad.matrix)))
        if not finite:
            raise self.fail(
                f"[{section}] scale, misalignment_deg", "the correction matrix overflows"
            )
        return triad


def read_calibration(path: str | Path) -> Calibration:
    """Read a calibration file; raises :class:`CalibrationFileError` naming the key at fault."""
    path = Path(path)
    label = str(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationFileError(f"{label}: no such calibration file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationFileError(f"{label}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise CalibrationFileError(f"{label}: cannot read the file ({exc.strerror})") from None
    r = _Reader(label)
    if doc.get("format") != CALIBRATION_FORMAT:
        raise r.fail("format", f"{_short(doc.get('format'))}; expected {CALIBRATION_FORMAT!r}")
    raw_units = doc.get("raw_units", "si")
    if raw_units not in ("si", "counts"):
        raise r.fail("raw_units", f"{_short(raw_units)}; expected 'si' or 'counts'")
    created = doc.get("created", dt.datetime(1970, 1, 1, tzinfo=dt.UTC))
    if not isinstance(created, dt.datetime):
        raise r.fail("created", f"{created!r} is not a TOML date-time")
    unknown = sorted(
        set(doc)
        - {"format", "sensor", "created", "source", "raw_units", *TRIADS, "noise", "inclinometer"}
    )
    if unknown:
        raise r.fail(", ".join(unknown), "unknown key(s)")
    noise = None
    if "noise" in doc:
        t = r.table(doc, "noise", _NOISE_TABLE_KEYS)
        vals = {
            k: r.vector(t, "noise", k, 3, required=k not in _NOISE_OPTIONAL, nan_ok=True)
            for k in _NOISE_KEYS
        }
        for k, v in vals.items():
            if np.any(v < 0):
                raise r.fail(f"[noise] {k}", "must not be negative")
            if k.endswith("_tau_s") and np.any(v == 0):
                raise r.fail(f"[noise] {k}", "a correlation time must be positive (nan = unknown)")
        noise = NoiseParameters(
            **vals, duration_s=r.number(t, "noise", "duration_s", math.nan, nan_ok=True)
        )
    incl = None
    if "inclinometer" in doc:
        t = r.table(doc, "inclinometer", _INCL_TABLE_KEYS)
        incl = InclinometerCorrection(
            pitch_transfer=r.vector(t, "inclinometer", "pitch_transfer", 3),
            roll_transfer=r.vector(t, "inclinometer", "roll_transfer", 3),
            pitch_cross_axis=r.vector(t, "inclinometer", "pitch_cross_axis", 10),
            roll_cross_axis=r.vector(t, "inclinometer", "roll_cross_axis", 10),
            rmse_before=r.number(t, "inclinometer", "rmse_before", math.nan, nan_ok=True),
            rmse_after=r.number(t, "inclinometer", "rmse_after", math.nan, nan_ok=True),
        )
    return Calibration(
        sensor=r.string(doc, "", "sensor"),
        created=created,
        source=r.string(doc, "", "source"),
        raw_units=raw_units,
        accelerometer=r.triad(doc, "accelerometer") if "accelerometer" in doc else None,
        gyroscope=r.triad(doc, "gyroscope") if "gyroscope" in doc else None,
        magnetometer=r.triad(doc, "magnetometer") if "magnetometer" in doc else None,
        noise=noise,
        inclinometer=incl,
    )
