"""Gridding: signal maps on a regular easting-northing grid (imaging step 3).

Positioned samples (``flag == 0``) are binned in square cells; repeated sweeps over a cell
average there. The ``"weighted"`` method then fills empty cells near covered ones with the
inverse-distance weighted average of the surrounding known cells, the approach of the thesis
(section 5.1.4: "missing points of signal intensity were approximated as the weighted average
of surrounding known points"). :func:`coverage_gaps` reports what part of a region was swept
and where the holes are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import xarray as xr
from matplotlib.path import Path as _PolygonPath
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from sweepmap.conventions import carrier_columns
from sweepmap.types import FloatArray, PositionedSamples

__all__ = ["Gap", "GapReport", "coverage_gaps", "grid_samples"]

Region = tuple[float, float, float, float]


#: Largest grid (cells) the imaging stage makes: 100 m^2 at 5 mm is 4e6.
MAX_CELLS = 50_000_000


def _axes(region: Region, spacing: float) -> tuple[FloatArray, FloatArray]:
    e0, e1, n0, n1 = region
    if not (e1 > e0 and n1 > n0):
        raise ValueError(f"region {region} is empty: need east_min < east_max, north_min < ...")
    ne = max(1, math.ceil((e1 - e0) / spacing - 1e-9))
    nn = max(1, math.ceil((n1 - n0) / spacing - 1e-9))
    if ne * nn > MAX_CELLS:
        raise ValueError(
            f"a {e1 - e0:.1f} m x {n1 - n0:.1f} m grid of {spacing * 1e3:g} mm cells has "
            f"{ne * nn:.3g} cells (more than {MAX_CELLS:.0e}): split the survey, or the "
            "positions have diverged"
        )
    easting = e0 + (np.arange(ne, dtype=np.float64) + 0.5) * spacing
    northing = n0 + (np.arange(nn, dtype=np.float64) + 0.5) * spacing
    return np.asarray(easting, np.float64), np.asarray(northing, np.float64)


def grid_samples(
    samples: PositionedSamples,
    *,
    spacing: float = 0.005,
    region: Region | None = None,
    method: Literal["mean", "weighted"] = "mean",
    fill_radius: float = 0.02,
    fill_power: float = 2.0,
    fill_neighbours: int = 12,
    reference_height: float | None = None,
) -> xr.Dataset:
    """Grid the positioned samples' signal.

    Parameters
    ----------
    samples : PositionedSamples
        Only rows with ``flag == 0`` and a finite signal and position are used.
    spacing : float, m
        Cell size (square cells).
    region : (east_min, east_max, north_min, north_max), m, optional
        Area of the grid (cells start at the minimum corner); default the bounding box of the
        used samples, widened by half a cell.
    method : {"mean", "weighted"}
        "mean": each cell holds the mean of its samples (NaN where none). "weighted": also
        fill empty cells within ``fill_radius`` (centre to centre) of covered ones with the
        inverse-distance weighted average ``sum w_j z_j / sum w_j``, ``w_j = d_j^-fill_power``,
        of up to ``fill_neighbours`` covered cells within ``fill_radius`` (thesis 5.1.4).
    fill_radius : float, m
    fill_power : float
    fill_neighbours : int
    reference_height : float or None, m
        Recorded in the attributes when the samples were height-normalised
        (:func:`sweepmap.imaging.normalise.normalise_height`).

    Returns
    -------
    xarray.Dataset
        Dims ``(northing, easting)`` (cell centres, m). Variables: ``re``, ``im`` [V] (cell
        means of the complex signal), ``magnitude`` [V] and ``phase`` [rad] of that mean,
        ``count`` (samples per cell), ``std`` [V] (sample sd of the complex signal in the
        cell, ``sqrt(sum |s - mean|^2 / (n - 1))``, NaN for fewer than 2 samples), ``mask``
        (bool, cell has samples) and ``filled`` (bool, value interpolated by "weighted").
        Attributes: spacing, method, fill_radius, reference_height (NaN when not normalised),
        time_offset, time_offset_sd, ground_balanced (0/1), n_samples, carriers_hz. Each extra
        carrier of a multi-tone detector (``samples.carriers``) adds ``re_<hz>``, ``im_<hz>``,
        ``magnitude_<hz>`` and ``phase_<hz>`` on the same cells
        (:func:`sweepmap.conventions.carrier_columns`).
    """
    if spacing <= 0:
        raise ValueError("spacing must be positive")
    if method not in ("mean", "weighted"):
        raise ValueError(f"method {method!r} is not 'mean' or 'weighted'")
    sig = samples.signal
    pos = samples.position_n
    use = (
        samples.positioned
        & np.isfinite(sig.real)
        & np.isfinite(sig.imag)
        & np.all(np.isfinite(pos[:, :2]), axis=1)
    )
    e, n, s = pos[use, 0], pos[use, 1], sig[use]
    if region is None:
        if e.size == 0:
            raise ValueError("no positioned samples to grid and no region given")
        half = 0.5 * spacing
        region = (
            float(e.min()) - half,
            float(e.max()) + half,
            float(n.min()) - half,
            float(n.max()) + half,
        )
    easting, northing = _axes(region, spacing)
    ne, nn = easting.size, northing.size
    ie = np.floor((e - region[0]) / spacing).astype(np.int64)
    jn = np.floor((n - region[2]) / spacing).astype(np.int64)
    inside = (ie >= 0) & (ie < ne) & (jn >= 0) & (jn < nn)
    cell = jn[inside] * ne + ie[inside]
    s = s[inside]
    size = ne * nn
    count = np.bincount(cell, minlength=size).astype(np.int64)
    sum_re = np.bincount(cell, weights=s.real, minlength=size)
    sum_im = np.bincount(cell, weights=s.imag, minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        re = sum_re / count
        im = sum_im / count
        # two-pass variance (subtract the cell mean first): no cancellation for large signals
        dev = np.abs(s - (re[cell] + 1j * im[cell])) ** 2
        ss = np.bincount(cell, weights=dev, minlength=size)
        std = np.where(count >= 2, np.sqrt(ss / (count - 1)), np.nan)
    covered = count > 0
    filled = np.zeros(size, dtype=bool)
    if method == "weighted" and covered.any() and (~covered).any():
        ce, cn = np.meshgrid(easting, northing)
        xy = np.stack([ce.ravel(), cn.ravel()], axis=1)
        tree = cKDTree(xy[covered])
        empty = np.flatnonzero(~covered)
        k = int(min(fill_neighbours, int(covered.sum())))
        dist, nb = tree.query(xy[empty], k=k, distance_upper_bound=fill_radius * (1 + 1e-9))
        dist = dist.reshape(empty.size, k)
        nb = nb.reshape(empty.size, k)
        valid = np.isfinite(dist)
        has = valid.any(axis=1)
        w = np.where(valid, np.maximum(dist, 1e-12) ** (-fill_power), 0.0)
        src = np.flatnonzero(covered)
        nb_cell = src[np.where(valid, nb, 0)]
        wsum = w.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            fre = (w * re[nb_cell]).sum(axis=1) / wsum
            fim = (w * im[nb_cell]).sum(axis=1) / wsum
        tgt = empty[has]
        re[tgt] = fre[has]
        im[tgt] = fim[has]
        filled[tgt] = True
    z = re + 1j * im
    shape = (nn, ne)
    coords = {
        "northing": ("northing", northing, {"units": "m", "long_name": "northing of cell centre"}),
        "easting": ("easting", easting, {"units": "m", "long_name": "easting of cell centre"}),
    }
    dims = ("northing", "easting")
    data_vars = {
        "re": (dims, re.reshape(shape), {"units": "V", "long_name": "in-phase detector output"}),
        "im": (dims, im.reshape(shape), {"units": "V", "long_name": "quadrature detector output"}),
        "magnitude": (
            dims,
            np.abs(z).reshape(shape),
            {"units": "V", "long_name": "magnitude of the mean complex output"},
        ),
        "phase": (
            dims,
            np.angle(z).reshape(shape),
            {"units": "rad", "long_name": "phase of the mean complex output"},
        ),
        "count": (dims, count.reshape(shape), {"units": "1", "long_name": "samples in cell"}),
        "std": (
            dims,
            std.reshape(shape),
            {"units": "V", "long_name": "sample sd of the complex output in cell"},
        ),
        "mask": (
            dims,
            covered.reshape(shape),
            {"units": "1", "long_name": "cell holds samples (covered)"},
        ),
        "filled": (
            dims,
            filled.reshape(shape),
            {"units": "1", "long_name": "value interpolated from neighbouring cells"},
        ),
    }
    attrs = {
        "spacing": float(spacing),
        "method": method,
        "fill_radius": float(fill_radius) if method == "weighted" else 0.0,
        "reference_height": float("nan") if reference_height is None else float(reference_height),
        "time_offset": float(samples.time_offset),
        "time_offset_sd": float(samples.time_offset_sd),
        "ground_balanced": int(bool(samples.ground_balanced)),
        "n_samples": int(s.size),
        "region": np.asarray(region, float),
        "carriers_hz": np.asarray(sorted(samples.carriers), float),
    }
    ds = xr.Dataset(data_vars=data_vars, coords=coords, attrs=attrs)
    for freq in sorted(samples.carriers):
        # the same cells (region) and rule for each extra carrier of a multi-tone detector
        one = grid_samples(
            samples.carrier(freq),
            spacing=spacing,
            region=region,
            method=method,
            fill_radius=fill_radius,
            fill_power=fill_power,
            fill_neighbours=fill_neighbours,
            reference_height=reference_height,
        )
        re_name, im_name = carrier_columns(freq)
        hz = re_name.removeprefix("re_")
        for var, name in (
            ("re", re_name),
            ("im", im_name),
            ("magnitude", f"magnitude_{hz}"),
            ("phase", f"phase_{hz}"),
        ):
            ds[name] = one[var]
            ds[name].attrs["long_name"] += f" at the {hz} Hz carrier"
    return ds


# --------------------------------------------------------------------------------------------
# Coverage
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Gap:
    """One uncovered patch: centroid easting, northing [m], area [m^2], cells."""

    easting: float
    northing: float
    area_m2: float
    n_cells: int


@dataclass(frozen=True)
class GapReport:
    """Result of :func:`coverage_gaps`.

    Attributes
    ----------
    covered_fraction : float -- covered share of the region's cells.
    region_area_m2 : float, m^2 -- area of the region's cells.
    gaps : tuple of Gap -- connected uncovered patches of at least ``min_area_m2``, largest
        first.
    """

    covered_fraction: float
    region_area_m2: float
    gaps: tuple[Gap, ...]


def coverage_gaps(
    ds: xr.Dataset,
    *,
    min_area_m2: float = 1e-3,
    region: Region | Sequence[tuple[float, float]] | None = None,
    sensing_radius: float = 0.0,
    include_filled: bool = False,
) -> GapReport:
    """Covered fraction of a region and the connected gaps in it.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`grid_samples`.
    min_area_m2 : float, m^2
        Smaller gaps are not listed (they still count against the covered fraction).
    region : rectangle (east_min, east_max, north_min, north_max) or polygon, optional
        A polygon is a sequence of (easting, northing) vertices. Default: the whole grid
        (the bounding box of the samples).
    sensing_radius : float, m
        Dilate the covered cells by a disc of this radius first (the coil senses beyond the
        path of its centre); 0 counts only cells the centre passed over.
    include_filled : bool
        Count cells filled by the "weighted" method as covered.

    Returns
    -------
    GapReport
    """
    spacing = float(ds.attrs["spacing"])
    covered = np.asarray(ds["mask"].values, bool).copy()
    if include_filled and "filled" in ds:
        covered |= np.asarray(ds["filled"].values, bool)
    if sensing_radius > 0:
        r = math.floor(sensing_radius / spacing)
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        disc = (xx**2 + yy**2) * spacing**2 <= sensing_radius**2 * (1 + 1e-9)
        covered = ndimage.binary_dilation(covered, structure=disc)
    ee, nn = np.meshgrid(ds["easting"].values, ds["northing"].values)
    if region is None:
        inside: NDArray[np.bool_] = np.ones(covered.shape, dtype=bool)
    elif len(region) == 4 and all(isinstance(v, (int, float)) for v in region):
        e0, e1, n0, n1 = (float(v) for v in region)  # type: ignore[arg-type]
        inside = (ee >= e0) & (ee <= e1) & (nn >= n0) & (nn <= n1)
    else:
        poly = _PolygonPath(np.asarray(region, float))
        inside = poly.contains_points(np.stack([ee.ravel(), nn.ravel()], axis=1)).reshape(
            covered.shape
        )
    n_inside = int(inside.sum())
    if n_inside == 0:
        raise ValueError("the region holds no cell centre of the grid")
    cell_area = spacing * spacing
    holes = inside & ~covered
    labels, n_labels = ndimage.label(holes)
    gaps = []
    if n_labels:
        idx = np.arange(1, n_labels + 1)
        sizes = ndimage.sum_labels(holes, labels, idx)
        ce = ndimage.mean(ee, labels, idx)
        cn = ndimage.mean(nn, labels, idx)
        for k in np.argsort(-sizes):
            area = float(sizes[k]) * cell_area
            if area >= min_area_m2:
                gaps.append(Gap(float(ce[k]), float(cn[k]), area, int(sizes[k])))
    return GapReport(
        covered_fraction=float((inside & covered).sum()) / n_inside,
        region_area_m2=n_inside * cell_area,
        gaps=tuple(gaps),
    )
