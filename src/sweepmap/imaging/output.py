"""Writing and plotting the signal maps (imaging step 5).

``write_maps`` stores the gridded dataset of :func:`sweepmap.imaging.grid.grid_samples` as
netCDF-4 (HDF5, engine h5netcdf); ``read_maps`` reads it back with the boolean masks restored.
``plot_maps`` draws magnitude, phase, in-phase and quadrature on a 2 x 2 figure, on an Agg
canvas of its own (no pyplot, no global backend change).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sweepmap.types import NavTrajectory

__all__ = ["MapsError", "plot_maps", "read_maps", "write_maps"]

_BOOL_VARIABLES = ("mask", "filled")
#: Appended to every maps file, then the SHA-256 (hex) of every byte before it and a newline.
#: HDF5 ignores bytes past its end of file, so netCDF readers (xarray, GDAL) read the file as
#: usual; :func:`read_maps` checks the digest before the HDF5 library parses anything,
#: because a damaged file can make that library loop for good (the fuzz test found one: a
#: flipped bit in an attribute message, on which h5py never returned).
CHECKSUM_TRAILER = b"\nSWEEPMAP-SHA256 "
_TRAILER_LEN = len(CHECKSUM_TRAILER) + 64 + 1


class MapsError(ValueError):
    """A maps file that cannot be read; the message names the file and the problem."""

_PANELS = (
    ("magnitude", "magnitude [V]", "viridis"),
    ("phase", "phase [rad]", "twilight"),
    ("re", "in-phase re [V]", "RdBu_r"),
    ("im", "quadrature im [V]", "RdBu_r"),
)


def write_maps(ds: xr.Dataset, path: str | Path) -> Path:
    """Write a map dataset to netCDF-4 (engine h5netcdf).

    Boolean variables are stored as int8 with a ``flag_meanings`` attribute (netCDF has no
    boolean type); :func:`read_maps` restores them. Every variable carries an HDF5
    Fletcher-32 checksum, so that damaged data is an error on reading, not wrong maps.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`sweepmap.imaging.grid.grid_samples`.
    path : str or Path
        Output file (``.nc``); parent directories are created.

    Returns
    -------
    Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = ds.copy()
    for name in _BOOL_VARIABLES:
        if name in out:
            attrs = dict(out[name].attrs, flag_values=[0, 1], flag_meanings="false true")
            out[name] = out[name].astype(np.int8)
            out[name].attrs = attrs
    attrs = {}
    for key, value in out.attrs.items():
        attrs[key] = int(value) if isinstance(value, bool | np.bool_) else value
    out.attrs = attrs
    encoding = {name: {"fletcher32": True} for name in out.variables if out[name].size}
    out.to_netcdf(path, engine="h5netcdf", encoding=encoding)
    path = Path(path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest().encode()
    with path.open("ab") as f:
        f.write(CHECKSUM_TRAILER + digest + b"\n")
    return path


def _check_trailer(path: Path) -> None:
    """MapsError when the file's checksum trailer (:data:`CHECKSUM_TRAILER`) is damaged or
    does not match; nothing when it matches or the file has none (another writer's file,
    or one cut before it: HDF5 itself reports a cut inside its data)."""
    data = path.read_bytes()
    tail = data[-_TRAILER_LEN:]
    if tail.startswith(CHECKSUM_TRAILER) and tail.endswith(b"\n"):
        digest = tail[len(CHECKSUM_TRAILER) : -1]
        if hashlib.sha256(data[:-_TRAILER_LEN]).hexdigest().encode() != digest:
            raise MapsError(f"{path}: damaged (its SHA-256 checksum does not match)")
        return
    if b"SWEEPMAP-SHA256" in data[-2 * _TRAILER_LEN :]:
        raise MapsError(f"{path}: damaged (its checksum trailer is cut or altered)")


def read_maps(path: str | Path) -> xr.Dataset:
    """Read a map dataset written by :func:`write_maps` (loaded into memory).

    Raises
    ------
    MapsError
        Missing file, not netCDF-4/HDF5, damaged (the whole-file checksum of
        :data:`CHECKSUM_TRAILER` or a variable's fails, truncated), or without the
        easting/northing grid (finite, strictly increasing cell centres).
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise MapsError(f"{path}: no such maps file")
    _check_trailer(path)
    try:
        # h5py first: on a file that is not HDF5, h5netcdf leaves a half-built object that
        # complains when it is garbage-collected
        with h5py.File(path, "r") as f:
            dict(f.attrs)  # damaged metadata fails here, before h5netcdf sees it
            f.visititems(lambda _, obj: dict(obj.attrs) and None)
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            out = ds.load()
    except (OSError, ValueError, KeyError, RuntimeError, TypeError, AttributeError) as exc:
        # h5py reports damage as any of these (a bad checksum is a KeyError or OSError)
        raise MapsError(f"{path}: not a readable maps file ({type(exc).__name__}: {exc})") from None
    for axis in ("easting", "northing"):
        if axis not in out.coords or out[axis].ndim != 1:
            raise MapsError(f"{path}: no {axis} coordinate (docs/outputs.md maps.nc)")
        values = np.asarray(out[axis].values, dtype=float)
        if not np.all(np.isfinite(values)) or np.any(np.diff(values) <= 0):
            raise MapsError(f"{path}: the {axis} cell centres are not finite and increasing")
    if "count" in out:
        # a flipped bit outside the checksummed data (an attribute such as _FillValue) can
        # blank or alter whole variables: the cells that hold samples must hold values
        count = np.asarray(out["count"].values, dtype=float)
        if not np.all(np.isfinite(count)) or np.any(count < 0):
            raise MapsError(f"{path}: the count variable is not a count (a damaged file?)")
        has = count > 0
        for name in ("re", "im", "magnitude", "phase"):
            if name in out and out[name].shape == count.shape:
                values = np.asarray(out[name].values, dtype=float)
                if not np.all(np.isfinite(values[has])):
                    raise MapsError(
                        f"{path}: {name} is missing in cells that hold samples (a damaged file?)"
                    )
    for name in _BOOL_VARIABLES:
        if name in out:
            attrs = {
                k: v
                for k, v in out[name].attrs.items()
                if k not in ("flag_values", "flag_meanings")
            }
            out[name] = out[name].astype(bool)
            out[name].attrs = attrs
    if "carriers_hz" in out.attrs:
        # netCDF stores a one-element attribute as a scalar
        out.attrs["carriers_hz"] = np.atleast_1d(np.asarray(out.attrs["carriers_hz"], float))
    return out


def plot_maps(
    ds: xr.Dataset,
    path: str | Path | None,
    *,
    trajectory: NavTrajectory | None = None,
    title: str = "",
) -> Figure:
    """Plot magnitude, phase, re and im of a map dataset and save a PNG (2 x 2 panels, or
    four stacked ones for a strip more than three times as long as it is wide).

    Cells without data (neither covered nor filled) are blank; axes are easting and northing
    in metres with equal aspect; each panel has a colour bar (re and im on a scale symmetric
    about zero). The coil-centre track of ``trajectory`` is drawn over every panel.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`sweepmap.imaging.grid.grid_samples`.
    path : str, Path or None
        PNG file to write (parent directories created); None only returns the figure.
    trajectory : NavTrajectory, optional
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    e = np.asarray(ds["easting"].values, float)
    n = np.asarray(ds["northing"].values, float)
    shown = np.asarray(ds["mask"].values, bool)
    if "filled" in ds:
        shown = shown | np.asarray(ds["filled"].values, bool)
    spacing = float(ds.attrs.get("spacing", e[1] - e[0] if e.size > 1 else 1.0))
    extent = (e[0] - spacing / 2, e[-1] + spacing / 2, n[0] - spacing / 2, n[-1] + spacing / 2)
    width, height = extent[1] - extent[0], extent[3] - extent[2]
    if width > 3.0 * height:  # a long strip (pinpoint sweeps): the panels one above another
        rows, cols = 4, 1
        size = (11.0, min(14.0, 1.2 + 4 * (0.9 + 9.0 * height / width)))
    else:
        rows, cols = 2, 2
        size = (11.0, 9.0)
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols)
    for ax, (name, label, cmap) in zip(axes.ravel(), _PANELS, strict=True):
        values = np.where(shown, np.asarray(ds[name].values, float), np.nan)
        kwargs: dict[str, float] = {}
        if name in ("re", "im") and np.isfinite(values).any():
            lim = float(np.nanmax(np.abs(values))) or 1.0
            kwargs = {"vmin": -lim, "vmax": lim}
        elif name == "phase":
            kwargs = {"vmin": -np.pi, "vmax": np.pi}
        image = ax.imshow(
            np.ma.masked_invalid(values),
            origin="lower",
            extent=extent,
            cmap=cmap,
            interpolation="nearest",
            **kwargs,
        )
        fig.colorbar(image, ax=ax, label=label, shrink=0.85)
        if trajectory is not None:
            ax.plot(
                trajectory.position_n[:, 0],
                trajectory.position_n[:, 1],
                color="k",
                lw=0.25,
                alpha=0.25,
            )
            ax.set_xlim(extent[0], extent[1])
            ax.set_ylim(extent[2], extent[3])
        ax.set_aspect("equal")
        ax.set_xlabel("easting [m]")
        ax.set_ylabel("northing [m]")
        ax.set_title(name)
    if title:
        fig.suptitle(title)
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120)
    return fig
