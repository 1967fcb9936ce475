"""Reading the files the earlier stages wrote into an output directory (docs/outputs.md).

The report stage works from the output directory only, so it stays decoupled from the
algorithms that made the files. Every reader returns None when its file is missing or cannot
be read; the caller then leaves that part out and says so.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from sweepmap.types import FloatArray

#: File names of the stages' outputs (docs/outputs.md).
RUN_JSON = "run.json"
TRAJECTORY_CSV = "trajectory.csv"
MARKER_FIXES_CSV = "marker_fixes.csv"
NAV_STATUS_CSV = "nav_status.csv"
TARGETS_CSV = "targets.csv"
CANNOT_ANALYSE_CSV = "cannot_analyse.csv"
MAPS_NC = "maps.nc"
MARKER_PLOTS = "markers/detection_*.png"
#: The map variables of maps.nc the report shows, with their units.
MAP_VARIABLES = {"magnitude": "V", "phase": "rad", "re": "V", "im": "V"}


def read_problem_areas(out_dir: Path) -> list[dict[str, Any]] | None:
    """The rows of cannot_analyse.csv (:func:`sweepmap.imaging.quality.read_areas`), [] when
    the file is absent, None when it cannot be read."""
    from sweepmap.imaging.quality import read_areas

    try:
        return read_areas(Path(out_dir) / CANNOT_ANALYSE_CSV)
    except (OSError, ValueError):
        return None


def read_run(out_dir: Path) -> dict[str, Any] | None:
    """run.json as a dict, or None."""
    path = Path(out_dir) / RUN_JSON
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def read_table(out_dir: Path, name: str) -> pd.DataFrame | None:
    """A CSV output (``trajectory.csv``, ``targets.csv``, ...) as a DataFrame, or None."""
    path = Path(out_dir) / name
    if not path.is_file():
        return None
    try:
        return pd.read_csv(path)
    except (OSError, ValueError):
        return None


def read_maps(out_dir: Path) -> xr.Dataset | None:
    """maps.nc loaded into memory (dims ``(northing, easting)``, cell centres in m), or None.

    ``mask`` is returned as bool (netCDF stores it as a small integer).
    """
    from sweepmap.imaging.output import MapsError
    from sweepmap.imaging.output import read_maps as read_maps_file

    path = Path(out_dir) / MAPS_NC
    if not path.is_file():
        return None
    try:
        # the imaging stage's reader: checksums and grid checked, masks restored
        return read_maps_file(path)
    except MapsError:
        return None


def marker_plots(out_dir: Path) -> list[Path]:
    """The marker detection plots (``markers/detection_*.png``), sorted by name."""
    return sorted(Path(out_dir).glob(MARKER_PLOTS))


def column(table: Any, name: str) -> FloatArray:
    """Column ``name`` of a table (DataFrame or mapping of arrays) as a float array."""
    return np.asarray(table[name], dtype=float)


def grid_spacing(maps: xr.Dataset) -> tuple[float, float]:
    """(d_easting, d_northing) [m] of a map grid, from its cell-centre coordinates."""
    e = np.asarray(maps["easting"], dtype=float)
    n = np.asarray(maps["northing"], dtype=float)
    de = float(np.median(np.abs(np.diff(e)))) if e.size > 1 else 1.0
    dn = float(np.median(np.abs(np.diff(n)))) if n.size > 1 else 1.0
    return de, dn
