"""GIS exports of a geo-referenced site: GeoPackage, GeoJSON, KML, CSV and GeoTIFF.

The site frame (easting, northing, upward; docs/conventions.md) is a local level frame whose
origin is at ``SiteConfig.latitude, longitude, altitude_m`` and whose +northing points
``SiteConfig.azimuth`` clockwise from true north. It is tied to WGS 84 by

1. a rotation of (easting, northing) by the azimuth into true (east, north)::

       east  =  easting cos(az) + northing sin(az)
       north = -easting sin(az) + northing cos(az)

2. the ellipsoidal azimuthal equidistant projection (PROJ ``aeqd``, WGS 84) centred on the
   site origin: a point at (east, north) lies at the geodesic distance ``hypot(east,
   north)`` from the origin, at the geodesic azimuth ``atan2(east, north)``. Over a site of
   metres to a kilometre this is the local tangent plane to well under a millimetre.

Heights are ``altitude_m + upward`` (ellipsoidal); the Earth's curvature drops the tangent
plane by ``d^2 / 2R`` (8 mm at 320 m), which is ignored.

Vector files are in WGS 84 (EPSG:4326, longitude/latitude in degrees); the GeoTIFF maps are
in the local projection above with the azimuth rotation in their affine transform, so that
their cells stay the site frame's cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from sweepmap.conventions import TARGET_COLUMNS
from sweepmap.report._inputs import (
    MAP_VARIABLES,
    MARKER_FIXES_CSV,
    TARGETS_CSV,
    TRAJECTORY_CSV,
    column,
    grid_spacing,
    read_maps,
    read_problem_areas,
    read_table,
)
from sweepmap.types import FloatArray, SiteConfig

#: Sampling interval [s] of the trajectory's line string and of its points layer.
TRAJECTORY_LINE_DT = 0.1
TRAJECTORY_POINTS_DT = 1.0
#: Category colours (KML aabbggrr and HTML #rrggbb) of the dig list.
CATEGORY_COLOURS = {
    "dig": "#d62728",
    "cannot-decide": "#ff7f0e",
    "likely-clutter": "#2ca02c",
    "cannot-analyse": "#7f7f7f",
}
#: Field names of the targets layer (WGS 84 exports) for each targets.csv column. GICHD's
#: minimum data requirements name their items in prose only; ``latitude``/``longitude`` are
#: IMSMA's own column names, and ``dig_category`` keeps sweepmap's dig decision apart from the
#: MDR's device "Category" (the ordnance type, known only once an item is dug up and
#: identified). docs/report.md has the mapping and its sources.
TARGET_FIELDS = {
    "target_id": "item_id",
    "rank": "dig_rank",
    "depth": "depth_m",
    "sd_easting": "sd_site_easting_m",
    "sd_northing": "sd_site_northing_m",
    "sd_depth": "sd_depth_m",
    "material": "material",
    "diameter": "diameter_m",
    "p_threat": "p_threat",
    "category": "dig_category",
}


@dataclass(frozen=True)
class SiteProjection:
    """The site frame's tie to WGS 84 (module docstring).

    Attributes
    ----------
    site : SiteConfig
    proj4 : str -- the local azimuthal equidistant projection (true east/north, m).
    """

    site: SiteConfig
    proj4: str

    @classmethod
    def of(cls, site: SiteConfig) -> SiteProjection:
        """The projection of ``site`` (latitude and longitude in radians)."""
        lat, lon = math.degrees(site.latitude), math.degrees(site.longitude)
        proj4 = (
            f"+proj=aeqd +lat_0={lat:.12f} +lon_0={lon:.12f} +x_0=0 +y_0=0 "
            "+ellps=WGS84 +datum=WGS84 +units=m +no_defs"
        )
        return cls(site, proj4)

    def crs(self) -> Any:
        """The local projection as a ``pyproj.CRS``."""
        from pyproj import CRS

        return CRS.from_proj4(self.proj4)

    def to_true(self, easting: ArrayLike, northing: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Site (easting, northing) [m] -> true (east, north) [m] from the site origin."""
        e, n = np.asarray(easting, dtype=float), np.asarray(northing, dtype=float)
        c, s = math.cos(self.site.azimuth), math.sin(self.site.azimuth)
        return c * e + s * n, -s * e + c * n

    def to_geodetic(
        self, easting: ArrayLike, northing: ArrayLike, upward: ArrayLike = 0.0
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Site coordinates [m] -> WGS 84 (latitude [rad], longitude [rad], height [m]).

        Parameters
        ----------
        easting, northing, upward : (N,) float, m

        Returns
        -------
        latitude, longitude : (N,) float, rad
        height : (N,) float, m -- ellipsoidal, ``altitude_m + upward``.
        """
        from pyproj import Transformer

        east, north = self.to_true(easting, northing)
        tr = Transformer.from_crs(self.crs(), "EPSG:4326", always_xy=True)
        lon, lat = tr.transform(east, north)
        height = self.site.altitude_m + np.asarray(upward, dtype=float)
        return (
            np.radians(np.asarray(lat, dtype=float)),
            np.radians(np.asarray(lon, dtype=float)),
            np.broadcast_to(height, np.shape(east)).astype(float),
        )

    def raster_transform(self, maps: Any) -> Any:
        """The ``affine.Affine`` of a maps.nc grid written north-up in site rows (row 0 at
        the largest northing), in the local projection: site cells rotated by the azimuth."""
        from affine import Affine

        e = np.asarray(maps["easting"], dtype=float)
        n = np.asarray(maps["northing"], dtype=float)
        de, dn = grid_spacing(maps)
        site = Affine(de, 0.0, float(e.min()) - de / 2, 0.0, -dn, float(n.max()) + dn / 2)
        c, s = math.cos(self.site.azimuth), math.sin(self.site.azimuth)
        return Affine(c, s, 0.0, -s, c, 0.0) @ site


def _lonlat_deg(proj: SiteProjection, e: ArrayLike, n: ArrayLike) -> tuple[FloatArray, FloatArray]:
    lat, lon, _ = proj.to_geodetic(e, n)
    return np.degrees(lon), np.degrees(lat)


def _targets_frame(proj: SiteProjection, targets: pd.DataFrame) -> pd.DataFrame:
    """The dig list with WGS 84 fields, in rank order (TARGET_FIELDS; extras kept)."""
    t = targets.sort_values("rank") if "rank" in targets else targets
    lon, lat = _lonlat_deg(proj, column(t, "easting"), column(t, "northing"))
    depth = column(t, "depth") if "depth" in t else np.zeros(len(t))
    out = pd.DataFrame({"latitude": lat, "longitude": lon})
    out["height_m"] = proj.site.altitude_m - depth
    for src, dst in TARGET_FIELDS.items():
        if src in t:
            out[dst] = t[src].to_numpy()
    out["site_easting_m"] = column(t, "easting")
    out["site_northing_m"] = column(t, "northing")
    extras = [c for c in t.columns if c not in TARGET_COLUMNS]
    for c in extras:
        out[c if c not in out else f"x_{c}"] = t[c].to_numpy()
    out["datum"] = "WGS 84"
    if proj.site.date is not None:
        out["survey_date"] = proj.site.date.isoformat()
    return out


def write_layer(gdf: Any, path: Path, layer: str, **kwargs: Any) -> None:
    """Write one GeoPackage layer as every sweepmap GeoPackage is written."""
    # GeoPackage 1.2 rather than the library's newest: the GDAL of current LTS distributions
    # (3.6) reads it without a warning
    gdf.to_file(
        path,
        layer=layer,
        driver="GPKG",
        engine="pyogrio",
        dataset_options={"VERSION": "1.2"},
        **kwargs,
    )


def _covered_polygons(proj: SiteProjection, maps: Any) -> list[Any]:
    """The covered area of the maps' mask as WGS 84 polygons (cells polygonised by
    ``rasterio.features.shapes`` in site coordinates, merged, then projected)."""
    import shapely
    from affine import Affine
    from rasterio.features import shapes
    from shapely.geometry import shape

    mask = np.asarray(maps["mask"], dtype=bool)
    e = np.asarray(maps["easting"], dtype=float)
    n = np.asarray(maps["northing"], dtype=float)
    de, dn = grid_spacing(maps)
    # rows in the file's northing order; the transform says where each row is
    rows_up = n[-1] < n[0] if n.size > 1 else False
    sign = -1.0 if rows_up else 1.0
    n0 = float(n[0]) - sign * dn / 2
    site_tf = Affine(de, 0.0, float(e[0]) - de / 2, 0.0, sign * dn, n0)
    if e.size > 1 and e[-1] < e[0]:
        site_tf = Affine(-de, 0.0, float(e[0]) + de / 2, 0.0, sign * dn, n0)
    polys = [
        shape(geom)
        for geom, value in shapes(mask.astype(np.uint8), mask=mask, transform=site_tf)
        if value == 1
    ]
    if not polys:
        return []
    merged = shapely.union_all(polys)

    def to_lonlat(xy: FloatArray) -> FloatArray:
        lon, lat = _lonlat_deg(proj, xy[:, 0], xy[:, 1])
        return np.column_stack([lon, lat])

    merged = shapely.transform(merged, to_lonlat)
    return list(getattr(merged, "geoms", [merged]))


def _write_kml(frame: pd.DataFrame, path: Path) -> None:
    import simplekml

    kml = simplekml.Kml(name="targets")  # the layer name GDAL reads
    for _, row in frame.iterrows():
        pnt = kml.newpoint(
            name=str(row.get("item_id", "")),
            coords=[(float(row["longitude"]), float(row["latitude"]))],
        )
        fields = [f"{k}: {v}" for k, v in row.items() if k not in ("latitude", "longitude")]
        pnt.description = "\n".join(fields)
        colour = CATEGORY_COLOURS.get(str(row.get("dig_category", "")), "#1f77b4")
        r, g, b = colour[1:3], colour[3:5], colour[5:7]
        pnt.style.iconstyle.color = f"ff{b}{g}{r}"
        for k, v in row.items():
            pnt.extendeddata.newdata(name=str(k), value=str(v))
    kml.save(str(path))


def _write_geotiffs(proj: SiteProjection, maps: Any, out_dir: Path) -> list[str]:
    import rasterio
    from rasterio.crs import CRS

    written = []
    crs = CRS.from_wkt(proj.crs().to_wkt())
    transform = proj.raster_transform(maps)
    n = np.asarray(maps["northing"], dtype=float)
    e = np.asarray(maps["easting"], dtype=float)
    mask = np.asarray(maps["mask"], dtype=bool) if "mask" in maps else None
    for name, unit in MAP_VARIABLES.items():
        if name not in maps:
            continue
        data = np.asarray(maps[name].transpose("northing", "easting"), dtype=np.float32).copy()
        if mask is not None:
            data[~mask] = np.nan
        # row 0 at the largest northing, column 0 at the smallest easting
        if n.size > 1 and n[0] < n[-1]:
            data = data[::-1]
        if e.size > 1 and e[0] > e[-1]:
            data = data[:, ::-1]
        fname = f"maps_{name}.tif"
        with rasterio.open(
            out_dir / fname,
            "w",
            driver="GTiff",
            height=data.shape[0],
            width=data.shape[1],
            count=1,
            dtype="float32",
            crs=crs,
            transform=transform,
            nodata=float("nan"),
        ) as dst:
            dst.write(data, 1)
            dst.update_tags(1, variable=name, units=unit)
            dst.update_tags(
                site_azimuth_deg=f"{math.degrees(proj.site.azimuth):.9f}",
                site_frame="rows run along -northing, columns along +easting of the site",
            )
        written.append(fname)
    return written


def write_gis(out_dir: Path, site: SiteConfig | None) -> list[str]:
    """Write the GIS exports of an output directory when the site is geo-referenced.

    Files (each only when its input exists): ``targets.gpkg`` with layers ``targets`` (the
    dig list, points), ``marker_fixes`` (points), ``trajectory`` (a line string sampled every
    ``TRAJECTORY_LINE_DT``), ``trajectory_points`` (every ``TRAJECTORY_POINTS_DT``, with
    time and 1-sigma), ``covered_area`` (polygons of the maps' mask) and ``cannot_analyse``
    (the areas of ``cannot_analyse.csv``, polygons with their reason);
    ``targets.geojson`` (RFC 7946, WGS 84), ``targets_wgs84.csv``, ``targets.kml`` and
    ``maps_<variable>.tif`` (GeoTIFF, local projection, NaN outside the mask).

    Parameters
    ----------
    out_dir : Path
        The output directory of ``sweepmap process``.
    site : SiteConfig or None
        The site's geo-reference; None writes nothing.

    Returns
    -------
    list of str
        The file names written, relative to ``out_dir``.

    Raises
    ------
    ImportError
        When the GIS libraries (pyproj, shapely, geopandas, pyogrio, rasterio, simplekml)
        are not installed.
    """
    if site is None:
        return []
    import geopandas as gpd
    from shapely.geometry import LineString

    out_dir = Path(out_dir)
    proj = SiteProjection.of(site)
    written: list[str] = []
    gpkg = out_dir / "targets.gpkg"
    if gpkg.exists():
        gpkg.unlink()  # layers are added one by one; never keep a stale one
    gpkg_layers = 0

    targets = read_table(out_dir, TARGETS_CSV)
    if targets is not None:
        frame = _targets_frame(proj, targets)
        gdf = gpd.GeoDataFrame(
            frame,
            geometry=gpd.points_from_xy(frame["longitude"], frame["latitude"]),
            crs="EPSG:4326",
        )
        write_layer(gdf, gpkg, "targets", geometry_type="Point")
        gpkg_layers += 1
        gdf.to_file(
            out_dir / "targets.geojson",
            driver="GeoJSON",
            engine="pyogrio",
            layer_options={"RFC7946": "YES", "COORDINATE_PRECISION": "9"},
        )
        frame.to_csv(out_dir / "targets_wgs84.csv", index=False, float_format="%.10g")
        _write_kml(frame, out_dir / "targets.kml")
        written += ["targets.geojson", "targets_wgs84.csv", "targets.kml"]

    fixes = read_table(out_dir, MARKER_FIXES_CSV)
    if fixes is not None:
        lon, lat = _lonlat_deg(proj, column(fixes, "easting"), column(fixes, "northing"))
        gdf = gpd.GeoDataFrame(
            fixes.rename(columns={"easting": "site_easting_m", "northing": "site_northing_m"}),
            geometry=gpd.points_from_xy(lon, lat),
            crs="EPSG:4326",
        )
        write_layer(gdf, gpkg, "marker_fixes", geometry_type="Point")
        gpkg_layers += 1

    traj = read_table(out_dir, TRAJECTORY_CSV)
    if traj is not None and len(traj) >= 2:
        t = column(traj, "time")
        lon, lat = _lonlat_deg(proj, column(traj, "easting"), column(traj, "northing"))
        height = site.altitude_m + column(traj, "upward")
        line_rows = _every(t, TRAJECTORY_LINE_DT)
        line = LineString(np.column_stack([lon[line_rows], lat[line_rows], height[line_rows]]))
        write_layer(
            gpd.GeoDataFrame(
                {"t_start": [float(t[0])], "t_end": [float(t[-1])]},
                geometry=[line],
                crs="EPSG:4326",
            ),
            gpkg,
            "trajectory",
        )
        rows = _every(t, TRAJECTORY_POINTS_DT)
        pts = traj.iloc[rows].rename(
            columns={"easting": "site_easting_m", "northing": "site_northing_m"}
        )
        write_layer(
            gpd.GeoDataFrame(
                pts.reset_index(drop=True),
                geometry=gpd.points_from_xy(lon[rows], lat[rows]),
                crs="EPSG:4326",
            ),
            gpkg,
            "trajectory_points",
            geometry_type="Point",
        )
        gpkg_layers += 2

    areas = read_problem_areas(out_dir)
    if areas:
        import shapely

        def to_lonlat(xy: FloatArray) -> FloatArray:
            lon, lat = _lonlat_deg(proj, xy[:, 0], xy[:, 1])
            return np.column_stack([lon, lat])

        write_layer(
            gpd.GeoDataFrame(
                {
                    k: [a[k] for a in areas]
                    for k in ("area_id", "reason", "area_m2", "n_samples", "t_start", "t_end")
                },
                geometry=[shapely.transform(a["polygon"], to_lonlat) for a in areas],
                crs="EPSG:4326",
            ),
            gpkg,
            "cannot_analyse",
            promote_to_multi=True,
        )
        gpkg_layers += 1

    maps = read_maps(out_dir)
    if maps is not None:
        if "mask" in maps:
            polys = _covered_polygons(proj, maps)
            if polys:
                de, dn = grid_spacing(maps)
                area = float(np.asarray(maps["mask"], dtype=bool).sum()) * de * dn
                write_layer(
                    gpd.GeoDataFrame(
                        {"part": np.arange(len(polys)), "covered_m2_total": area},
                        geometry=polys,
                        crs="EPSG:4326",
                    ),
                    gpkg,
                    "covered_area",
                    promote_to_multi=True,
                )
                gpkg_layers += 1
        written += _write_geotiffs(proj, maps, out_dir)
    if gpkg_layers:
        written.insert(0, "targets.gpkg")
    return written


def _every(t: FloatArray, dt: float) -> np.ndarray:
    """Indices of ``t`` about every ``dt`` seconds, always with the last sample."""
    bins = np.floor((t - t[0]) / dt).astype(np.int64)
    rows = np.flatnonzero(np.diff(bins, prepend=-1) != 0)
    if rows[-1] != t.size - 1:
        rows = np.append(rows, t.size - 1)
    return rows
