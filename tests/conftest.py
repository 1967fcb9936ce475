"""Shared pytest fixtures. Each helper prefixes its fixtures with its area (``io_``, ...)."""

from __future__ import annotations

# one OpenBLAS kernel family on every x86-64 machine, as `make test` sets it (Makefile,
# docs/golden.md); effective only when numpy is not loaded yet, as under a plain `pytest`
import os as _os
import platform as _platform
import sys as _sys

if _platform.machine() == "x86_64" and "numpy" not in _sys.modules:
    _os.environ.setdefault("OPENBLAS_CORETYPE", "Haswell")

# --- io (sweepmap.io: session reader/writer) ------------------------------------------------
import csv as _io_csv
from collections.abc import Callable as _IoCallable
from pathlib import Path as _IoPath

import numpy as _io_np
import pytest as _io_pytest

IO_IMU_RATE = 100.0
IO_DETECTOR_RATE = 50.0


def _io_write_csv(path: _IoPath, columns: dict[str, list[str]]) -> None:
    names = list(columns)
    rows = zip(*(columns[n] for n in names), strict=True)
    with path.open("w", newline="") as fh:
        writer = _io_csv.writer(fh)
        writer.writerow(names)
        writer.writerows(rows)


def _io_read_csv(path: _IoPath) -> dict[str, list[str]]:
    with path.open(newline="") as fh:
        reader = _io_csv.reader(fh)
        names = next(reader)
        data: dict[str, list[str]] = {n: [] for n in names}
        for row in reader:
            for n, cell in zip(names, row, strict=True):
                data[n].append(cell)
    return data


@_io_pytest.fixture
def io_tiny_session(tmp_path: _IoPath) -> _IoPath:
    """A minimal valid survey session (CSV tables) in ``tmp_path / "tiny"``.

    imu.csv: 2 s at 100 Hz (200 rows, time 0.00 .. 1.99), acc_z = 9.81 plus 0.01 m/s^2 noise,
    acc_x/acc_y and gyro noise only. detector.csv: 2 s at 50 Hz (100 rows), re/im noise.
    """
    rng = _io_np.random.default_rng(12345)
    root = tmp_path / "tiny"
    root.mkdir()
    (root / "session.toml").write_text(
        'format = "sweepmap-session/1"\nkind = "survey"\n\n[imu]\nunits = "si"\n'
    )
    n = 200
    t = _io_np.arange(n) / IO_IMU_RATE
    imu = {"time": t}
    for axis, mean in zip("xyz", (0.0, 0.0, 9.81), strict=True):
        imu[f"acc_{axis}"] = mean + 0.01 * rng.standard_normal(n)
    for axis in "xyz":
        imu[f"gyro_{axis}"] = 0.001 * rng.standard_normal(n)
    _io_write_csv(root / "imu.csv", {k: [repr(float(x)) for x in v] for k, v in imu.items()})
    m = 100
    det = {
        "time": _io_np.arange(m) / IO_DETECTOR_RATE,
        "re": 1e-4 * rng.standard_normal(m),
        "im": 1e-4 * rng.standard_normal(m),
    }
    _io_write_csv(root / "detector.csv", {k: [repr(float(x)) for x in v] for k, v in det.items()})
    return root


@_io_pytest.fixture
def io_edit_csv() -> _IoCallable[[_IoPath, _IoCallable[[dict[str, list[str]]], None]], None]:
    """``edit(path, change)``: read a CSV as {column: [cell text]}, let ``change`` modify the
    dict in place (cells, columns, rows), write it back."""

    def edit(path: _IoPath, change: _IoCallable[[dict[str, list[str]]], None]) -> None:
        data = _io_read_csv(path)
        change(data)
        _io_write_csv(path, data)

    return edit


@_io_pytest.fixture
def io_shared_data() -> _IoPath:
    """``../shared/data`` next to the repository; skips the test when it is absent."""
    root = _IoPath(__file__).resolve().parents[1].parent / "shared" / "data"
    if not root.is_dir():
        _io_pytest.skip(f"shared data folder not found: {root} (needed for real recordings)")
    return root


# --- end io ---------------------------------------------------------------------------------
