"""Where the survey cannot be analysed: the "cannot-analyse" areas of the dig list.

A detector sample that is flagged (saturated, not finite, inside a navigation gap, height
unknown) or whose coil-centre position is too uncertain says nothing trustworthy about the
ground under the head at that moment. Such ground is neither cleared nor characterised: it
must be checked by hand. :func:`problem_areas` turns those samples into areas of the site:
the union of discs of the head's footprint radius about each such sample, per reason, as
polygons (shapely). A sample without any pose (before or after the navigation) cannot be
placed; those are reported as time intervals instead.

The areas are conservative by design: ground swept well on another pass is still listed when
one pass over it was bad, because a saturating object or a navigation gap there is itself
a reason to look (docs/reliability.md). The targets stage lists every area as a
"cannot-analyse" row of the dig list; the report draws them.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from numpy.typing import NDArray

from sweepmap.types import (
    FLAG_NAVIGATION_GAP,
    FLAG_NO_HEIGHT,
    FLAG_NOT_FINITE,
    FLAG_OUTSIDE_NAVIGATION,
    FLAG_POSITION_UNCERTAIN,
    FLAG_SATURATED,
    FloatArray,
    PositionedSamples,
)

#: Reasons, in the order a sample is attributed to one (the first that applies).
REASONS: tuple[tuple[str, int], ...] = (
    ("detector saturated", FLAG_SATURATED),
    ("detector reading not finite", FLAG_NOT_FINITE),
    ("navigation gap", FLAG_NAVIGATION_GAP),
    ("height unknown", FLAG_NO_HEIGHT),
    ("position uncertain", FLAG_POSITION_UNCERTAIN),
)
POSITION_UNCERTAIN = "position uncertain"

#: Columns of ``cannot_analyse.csv`` (docs/outputs.md).
AREA_COLUMNS: tuple[str, ...] = (
    "area_id",
    "reason",
    "easting",
    "northing",
    "area_m2",
    "n_samples",
    "t_start",
    "t_end",
    "polygon_wkt",
)


@dataclass(frozen=True)
class ProblemArea:
    """One connected area that cannot be analysed.

    Attributes
    ----------
    area_id : str -- ``A1``, ``A2``, ... (largest first).
    reason : str -- one of :data:`REASONS` or :data:`POSITION_UNCERTAIN`.
    polygon : shapely.Polygon -- in site coordinates (easting, northing), m.
    n_samples : int -- the detector samples behind it.
    t_start, t_end : float, s -- the first and last of them (detector clock).
    """

    area_id: str
    reason: str
    polygon: shapely.Polygon
    n_samples: int
    t_start: float
    t_end: float

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)

    @property
    def centroid_n(self) -> FloatArray:
        """(2,) float, m -- easting, northing of the area's centroid."""
        c = self.polygon.centroid
        return np.array([c.x, c.y])


@dataclass(frozen=True)
class QualityReport:
    """Result of :func:`problem_areas`.

    Attributes
    ----------
    areas : tuple of ProblemArea -- largest first.
    unpositioned : tuple of (t_start, t_end, n) -- runs of samples with no pose at all
        (outside the navigation), detector clock, s.
    counts : dict reason -> int -- flagged samples per reason (a sample counts once, under
        the first reason that applies), plus ``"unpositioned"``.
    """

    areas: tuple[ProblemArea, ...]
    unpositioned: tuple[tuple[float, float, int], ...]
    counts: dict[str, int]

    def __iter__(self) -> Iterator[ProblemArea]:
        return iter(self.areas)

    def summary(self) -> dict[str, object]:
        """For run.json: areas (reason, m^2, samples) and unpositioned intervals."""
        return {
            "areas": [
                {
                    "area_id": a.area_id,
                    "reason": a.reason,
                    "area_m2": round(a.area_m2, 5),
                    "n_samples": a.n_samples,
                }
                for a in self.areas
            ],
            "area_m2": round(sum(a.area_m2 for a in self.areas), 5),
            "unpositioned": [[t0, t1, n] for t0, t1, n in self.unpositioned],
            "counts": dict(self.counts),
        }


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(begin, end) index pairs, end exclusive, of the True runs of ``mask``."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def problem_areas(
    samples: PositionedSamples,
    *,
    footprint_m: float = 0.14,
    resolution: int = 8,
) -> QualityReport:
    """The areas of a survey whose detector data cannot be analysed.

    Parameters
    ----------
    samples : PositionedSamples
        The imaging stage's samples (:func:`sweepmap.imaging.georeference`, and
        :func:`~sweepmap.imaging.georef.flag_uncertain_positions` for the
        "position uncertain" reason).
    footprint_m : float, m
        Radius of the ground one sample speaks for: the head's radius (a 280 mm double-D
        senses an object anywhere under it, thesis section 5.1.1).
    resolution : int
        Segments per quarter circle of the discs (shapely's ``quad_segs``).

    Returns
    -------
    QualityReport
    """
    if not (footprint_m > 0 and math.isfinite(footprint_m)):
        raise ValueError(f"footprint_m must be a positive length, got {footprint_m!r}")
    flag = np.asarray(samples.flag, np.int64)
    t = np.asarray(samples.time, float)
    en = np.asarray(samples.position_n, float)[:, :2]
    placed = np.all(np.isfinite(en), axis=1)
    remaining = placed.copy()
    counts: dict[str, int] = {}
    groups: list[tuple[str, NDArray[np.bool_]]] = []
    for reason, bit in REASONS:
        sel = remaining & ((flag & bit) != 0)
        remaining &= ~sel
        groups.append((reason, sel))
    found: list[tuple[str, shapely.Polygon, NDArray[np.intp]]] = []
    for reason, sel in groups:
        counts[reason] = int(sel.sum())
        if not sel.any():
            continue
        idx = np.flatnonzero(sel)
        points = shapely.points(en[idx])
        discs = shapely.buffer(points, footprint_m, quad_segs=resolution)
        union = shapely.union_all(discs)
        # outlines simplified to a few mm: files stay small, the area hardly changes
        union = union.simplify(footprint_m / 30, preserve_topology=True)
        polygons = list(getattr(union, "geoms", [union]))
        # which polygon holds each sample: the disc's centre lies inside exactly one
        tree = shapely.STRtree(polygons)
        member = tree.query(points, predicate="intersects")
        owner = np.full(idx.size, -1, dtype=np.intp)
        owner[member[0]] = member[1]
        for k, poly in enumerate(polygons):
            found.append((reason, poly, idx[owner == k]))
    found.sort(key=lambda f: -f[1].area)
    areas = tuple(
        ProblemArea(
            area_id=f"A{k + 1}",
            reason=reason,
            polygon=poly,
            n_samples=int(members.size),
            t_start=float(t[members].min()) if members.size else math.nan,
            t_end=float(t[members].max()) if members.size else math.nan,
        )
        for k, (reason, poly, members) in enumerate(found)
    )
    outside = ~placed | ((flag & FLAG_OUTSIDE_NAVIGATION) != 0)
    counts["unpositioned"] = int(outside.sum())
    unpositioned = tuple(
        (float(t[a]), float(t[b - 1]), int(b - a)) for a, b in _runs(outside)
    )
    return QualityReport(areas, unpositioned, counts)


def write_areas(report: QualityReport, path: str | Path) -> Path:
    """``cannot_analyse.csv``: one row per area (:data:`AREA_COLUMNS`), site coordinates,
    the outline as WKT."""
    path = Path(path)
    lines = [",".join(AREA_COLUMNS)]
    for a in report.areas:
        c = a.centroid_n
        wkt = shapely.to_wkt(a.polygon, rounding_precision=4)
        lines.append(
            f'{a.area_id},{a.reason},{c[0]:.4f},{c[1]:.4f},{a.area_m2:.5f},{a.n_samples},'
            f'{a.t_start:.3f},{a.t_end:.3f},"{wkt}"'
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def read_areas(path: str | Path) -> list[dict[str, object]]:
    """Rows of ``cannot_analyse.csv`` as dicts, ``polygon`` a shapely Polygon; [] when the
    file does not exist (a run without problem areas or from before they existed)."""
    import csv

    path = Path(path)
    if not path.exists():
        return []
    rows: list[dict[str, object]] = []
    with path.open(newline="") as fh:
        for k, row in enumerate(csv.DictReader(fh), start=2):
            missing = [c for c in AREA_COLUMNS if c not in row]
            if missing:
                raise ValueError(f"{path}: missing columns {missing}")
            try:
                polygon = shapely.from_wkt(row["polygon_wkt"])
                item: dict[str, object] = {
                    "area_id": row["area_id"],
                    "reason": row["reason"],
                    "easting": float(row["easting"]),
                    "northing": float(row["northing"]),
                    "area_m2": float(row["area_m2"]),
                    "n_samples": int(row["n_samples"]),
                    "t_start": float(row["t_start"]),
                    "t_end": float(row["t_end"]),
                    "polygon": polygon,
                }
            except (ValueError, shapely.errors.GEOSException) as exc:
                raise ValueError(f"{path} line {k}: {exc}") from None
            rows.append(item)
    return rows


__all__ = [
    "AREA_COLUMNS",
    "POSITION_UNCERTAIN",
    "REASONS",
    "ProblemArea",
    "QualityReport",
    "problem_areas",
    "read_areas",
    "write_areas",
]
