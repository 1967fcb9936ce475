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

CALIBRATION_FORMAT = "sweepmap-calibration/1"
TRIADS = ("accelerometer", "gyroscope", "magnetometer")
_NOISE_KEYS = (
    "acc_noise_density",
    "acc_bias_instability",
    "gyro_noise_density",
    "gyro_bias_instability",
    "mag_noise_density",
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


class _Reader:
    def __init__(self, label: str) -> None:
        self.label = label

    def fail(self, key: str, message: str) -> CalibrationFileError:
        return CalibrationFileError(f"{self.label}: {key}: {message}")

    def vector(
        self, table: dict[str, Any], section: str, key: str, n: int, required: bool = True
    ) -> np.ndarray:
        if key not in table:
            if required:
                raise self.fail(f"[{section}] {key}", "missing")
            return np.full(n, np.nan)
        value = table[key]
        try:
            arr = np.asarray([float(v) for v in value], dtype=float)
        except (TypeError, ValueError):
            raise self.fail(f"[{section}] {key}", f"{value!r} is not a list of numbers") from None
        if arr.shape != (n,):
            raise self.fail(f"[{section}] {key}", f"needs {n} numbers, has {arr.size}")
        return arr

    def number(
        self, table: dict[str, Any], section: str, key: str, default: float | None = None
    ) -> float:
        if key not in table:
            if default is None:
                raise self.fail(f"[{section}] {key}", "missing")
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(f"[{section}] {key}", f"{value!r} is not a number")
        return float(value)

    def triad(self, table: Any, section: str) -> TriadCalibration:
        if not isinstance(table, dict):
            raise self.fail(f"[{section}]", "is not a table")
        for key in ("static_intervals", "rmse_before", "rmse_after"):
            self.number(table, section, key)
        scale = self.vector(table, section, "scale", 3)
        if not np.all(np.isfinite(scale)) or np.any(scale == 0):
            raise self.fail(f"[{section}] scale", "must be finite and non-zero")
        bias = self.vector(table, section, "bias", 3)
        if not np.all(np.isfinite(bias)):
            raise self.fail(f"[{section}] bias", "must be finite")
        mis = np.radians(self.vector(table, section, "misalignment_deg", 3))
        if not np.all(np.isfinite(mis)):
            raise self.fail(f"[{section}] misalignment_deg", "must be finite")
        align = self.vector(table, section, "alignment", 4, required=False)
        if np.all(np.isnan(align)):
            align = np.array([1.0, 0.0, 0.0, 0.0])
        if abs(np.linalg.norm(align) - 1.0) > 1e-6:
            raise self.fail(f"[{section}] alignment", "is not a unit quaternion")
        return TriadCalibration(
            bias=bias,
            scale=scale,
            misalignment=mis,
            units=str(table.get("units", "")),
            bias_sd=self.vector(table, section, "bias_sd", 3, required=False),
            scale_sd=self.vector(table, section, "scale_sd", 3, required=False),
            misalignment_sd=np.radians(
                self.vector(table, section, "misalignment_sd_deg", 3, required=False)
            ),
            static_intervals=int(self.number(table, section, "static_intervals")),
            rmse_before=self.number(table, section, "rmse_before"),
            rmse_after=self.number(table, section, "rmse_after"),
            method=str(table.get("method", "")),
            iterations=int(self.number(table, section, "iterations", 0.0)),
            reference=self.number(table, section, "reference", math.nan),
            alignment=align,
        )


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
    r = _Reader(label)
    if doc.get("format") != CALIBRATION_FORMAT:
        raise r.fail("format", f"{doc.get('format')!r}; expected {CALIBRATION_FORMAT!r}")
    raw_units = str(doc.get("raw_units", "si"))
    if raw_units not in ("si", "counts"):
        raise r.fail("raw_units", f"{raw_units!r}; expected 'si' or 'counts'")
    created = doc.get("created", dt.datetime(1970, 1, 1, tzinfo=dt.UTC))
    if not isinstance(created, dt.datetime):
        raise r.fail("created", f"{created!r} is not a TOML date-time")
    noise = None
    if "noise" in doc:
        t = doc["noise"]
        vals = {
            k: r.vector(t, "noise", k, 3, required=k != "mag_noise_density") for k in _NOISE_KEYS
        }
        noise = NoiseParameters(**vals, duration_s=r.number(t, "noise", "duration_s", math.nan))
    incl = None
    if "inclinometer" in doc:
        t = doc["inclinometer"]
        incl = InclinometerCorrection(
            pitch_transfer=r.vector(t, "inclinometer", "pitch_transfer", 3),
            roll_transfer=r.vector(t, "inclinometer", "roll_transfer", 3),
            pitch_cross_axis=r.vector(t, "inclinometer", "pitch_cross_axis", 10),
            roll_cross_axis=r.vector(t, "inclinometer", "roll_cross_axis", 10),
            rmse_before=r.number(t, "inclinometer", "rmse_before", math.nan),
            rmse_after=r.number(t, "inclinometer", "rmse_after", math.nan),
        )
    unknown = sorted(
        set(doc)
        - {"format", "sensor", "created", "source", "raw_units", *TRIADS, "noise", "inclinometer"}
    )
    if unknown:
        raise r.fail(", ".join(unknown), "unknown key(s)")
    return Calibration(
        sensor=str(doc.get("sensor", "")),
        created=created,
        source=str(doc.get("source", "")),
        raw_units=raw_units,
        accelerometer=r.triad(doc["accelerometer"], "accelerometer")
        if "accelerometer" in doc
        else None,
        gyroscope=r.triad(doc["gyroscope"], "gyroscope") if "gyroscope" in doc else None,
        magnetometer=r.triad(doc["magnetometer"], "magnetometer")
        if "magnetometer" in doc
        else None,
        noise=noise,
        inclinometer=incl,
    )
