"""A library of known buried items: threats and clutter as the physics sees them.

Each :class:`LibraryItem` is one or more spheroidal metal parts
(:func:`sweepmap.physics.objects.make_object`) with ranges of size, proportions and tilt, so
that the physics can turn it into moment tensors ``M`` [m^3] at the detector frequency
(:meth:`LibraryItem.draw`). The threat classifier (:mod:`sweepmap.targets.classify`) learns
the features of every item from such draws.

The built-in items (``library.toml`` next to this module) mirror the simulator's threat (the
low-metal anti-personnel mine: a steel firing pin and spring) and clutter mix (foil, steel
fragments, nails, brass cartridge cases, balls of five metals), with the size ranges of real
variation. A user file in the same layout adds items, or replaces a built-in item of the same
name: ``load_library("site_items.toml")``.

References
----------
Novacek, P. (2017). Doctoral thesis, CTU Prague, section 5.1.1 (a priori information about the
possible buried objects: "the number of types of landmines in a given area is limited").
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RegularGridInterpolator

from sweepmap.conventions import DEG, MATERIAL_CLASSES
from sweepmap.physics import objects

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

__all__ = [
    "BUILTIN_LIBRARY",
    "ItemPart",
    "Library",
    "LibraryError",
    "LibraryItem",
    "load_library",
]

#: Resource name of the built-in library inside this package.
BUILTIN_LIBRARY: Final = "library.toml"

_ITEM_KEYS: Final = frozenset(
    {
        "name",
        "threat",
        "description",
        "kind",
        "material",
        "diameter_m",
        "aspect",
        "scale",
        "tilt_deg",
        "weight",
        "part",
    }
)
_PART_KEYS: Final = frozenset({"kind", "material", "diameter_m", "offset_m", "aspect"})
_DEFAULT_TILT: Final = (0.0, 90.0 * DEG)  # clutter lies any way up


class LibraryError(ValueError):
    """A library file that cannot be used; the message names the file, the item and the key."""


@dataclass(frozen=True)
class ItemPart:
    """One metal part of a library item at its nominal size.

    Attributes
    ----------
    kind : str -- a key of :data:`sweepmap.physics.objects.OBJECT_KINDS`.
    material : str -- a key of :data:`sweepmap.physics.objects.MATERIALS`.
    diameter_m : float, m -- nominal equivalent-sphere diameter (scaled by the item's scale).
    offset_m : float, m -- position along the item's axis (kept for the record; a dipole
        sees the sum of the parts' tensors).
    aspect : (2,) float or None -- range of the kind's aspect ratio (None: the kind's default).
    """

    kind: str
    material: str
    diameter_m: float
    offset_m: float = 0.0
    aspect: tuple[float, float] | None = None

    def body(self, scale: float, aspect: float | None = None) -> objects.Spheroid:
        """The part's spheroid at ``scale`` times its nominal size (aspect: None = default)."""
        params = {} if aspect is None else {"aspect": aspect}
        return objects.make_object(self.kind, self.material, self.diameter_m * scale, **params)


@dataclass(frozen=True)
class LibraryItem:
    """A known item: name, threat, and the physical description of its metal.

    Attributes
    ----------
    name : str
    threat : bool
    description : str
    parts : tuple of ItemPart -- the metal, at nominal size.
    scale : (2,) float -- range of the overall size factor (drawn uniformly).
    tilt : (2,) float, rad -- range of the tilt of the item's axis from vertical (drawn
        uniformly; the azimuth is uniform).
    weight : float -- relative abundance within its class (threat or clutter).
    """

    name: str
    threat: bool
    description: str
    parts: tuple[ItemPart, ...]
    scale: tuple[float, float] = (1.0, 1.0)
    tilt: tuple[float, float] = _DEFAULT_TILT
    weight: float = 1.0

    @property
    def material_class(self) -> str:
        """``"ferrous"`` when any part is ferromagnetic, else ``"non-ferrous"``."""
        ferrous = any(
            objects.MATERIALS[p.material].material_class == MATERIAL_CLASSES[0] for p in self.parts
        )
        return MATERIAL_CLASSES[0] if ferrous else MATERIAL_CLASSES[1]

    @property
    def diameter_range_m(self) -> tuple[float, float]:
        """Range [m] of the equivalent-sphere diameter of all parts together."""
        d3 = sum(p.diameter_m**3 for p in self.parts) ** (1.0 / 3.0)
        return d3 * self.scale[0], d3 * self.scale[1]

    def moment_tensor(
        self, frequency_hz: float, scale: float = 1.0, aspects: tuple[float | None, ...] = ()
    ) -> ComplexArray:
        """(3, 3) complex moment tensor [m^3] in item axes (the symmetry axis is z).

        The dipole sum of the parts' tensors (they share the item's axis), which is what a
        detector sees of parts a few millimetres apart at a working distance of decimetres.

        Parameters
        ----------
        frequency_hz : float, Hz
        scale : float -- size factor applied to every part.
        aspects : tuple of float or None -- per-part aspect ratio (missing: the default).
        """
        total = np.zeros((3, 3), dtype=complex)
        for k, part in enumerate(self.parts):
            aspect = aspects[k] if k < len(aspects) else None
            total += part.body(scale, aspect).moment_tensor(frequency_hz)
        return total

    def draw(
        self, frequency_hz: float, n: int, rng: np.random.Generator
    ) -> tuple[ComplexArray, ComplexArray]:
        """Random instances: size, proportions and orientation drawn from the item's ranges.

        Parameters
        ----------
        frequency_hz : float, Hz
        n : int -- number of instances.
        rng : numpy Generator

        Returns
        -------
        moment_n : (n, 3, 3) complex, m^3 -- tensors in site axes (easting, northing, upward).
        principal : (n, 3) complex, m^3 -- principal moments, largest magnitude first.
        """
        moment_n, principal = self.draw_spectra((frequency_hz,), n, rng)
        return moment_n[0], principal[0]

    def draw_spectra(
        self, frequencies_hz: Sequence[float], n: int, rng: np.random.Generator
    ) -> tuple[ComplexArray, ComplexArray]:
        """The same random instances as :meth:`draw`, seen at several frequencies.

        Parameters
        ----------
        frequencies_hz : sequence of F floats, Hz
        n : int -- number of instances.
        rng : numpy Generator -- drawn from exactly as by :meth:`draw` (one frequency gives
            the same instances).

        Returns
        -------
        moment_n : (F, n, 3, 3) complex, m^3 -- tensors in site axes.
        principal : (F, n, 3) complex, m^3 -- principal moments, ordered by magnitude at the
            first frequency (the same axes at every frequency).
        """
        freqs = [float(f) for f in frequencies_hz]
        scales = rng.uniform(self.scale[0], self.scale[1], n)
        diag = np.zeros((len(freqs), n, 3), dtype=complex)
        for part in self.parts:
            aspects = (
                rng.uniform(part.aspect[0], part.aspect[1], n) if part.aspect is not None else None
            )
            for k, f in enumerate(freqs):
                diag[k] += _part_moments(part, f, self.scale, scales, aspects)
        tilt = rng.uniform(self.tilt[0], self.tilt[1], n)
        azimuth = rng.uniform(-math.pi, math.pi, n)
        rot = axis_rotation(tilt, azimuth)
        idx = np.arange(3)
        order = np.argsort(-np.abs(diag[0]), axis=1)
        moments, principal = [], []
        for k in range(len(freqs)):
            moment_o = np.zeros((n, 3, 3), dtype=complex)
            moment_o[:, idx, idx] = diag[k]
            moments.append(objects.tensor_in_frame(moment_o, rot))
            principal.append(np.take_along_axis(diag[k], order, axis=1))
        return np.stack(moments), np.stack(principal)


#: Nodes of the interpolation tables of :func:`_part_moments` (log-spaced scale and aspect).
_TABLE_SCALES: Final = 33
_TABLE_ASPECTS: Final = 9


def _part_moments(
    part: ItemPart,
    frequency_hz: float,
    scale_range: tuple[float, float],
    scales: FloatArray,
    aspects: FloatArray | None,
) -> ComplexArray:
    """(n, 3) principal moments [m^3] of a part at many scales (and aspects), by table.

    The physics (:meth:`sweepmap.physics.objects.Spheroid.moment_tensor`) is evaluated on a
    log-spaced grid of scale (and aspect) over the ranges; ``M / scale^3`` -- the shape and
    material factor, smooth in the logarithms -- is interpolated linearly between the nodes
    (relative error below 1e-3, tested against the direct evaluation) so that thousands of
    draws cost a few hundred evaluations.
    """
    s0, s1 = scale_range
    s_nodes = np.geomspace(s0, s1, _TABLE_SCALES) if s1 > s0 else np.array([s0])
    if aspects is None or part.aspect is None:
        table = np.array(
            [np.diagonal(part.body(s).moment_tensor(frequency_hz)) / s**3 for s in s_nodes]
        )
        if len(s_nodes) == 1:
            return np.asarray(np.broadcast_to(table[0], (len(scales), 3)) * scales[:, None] ** 3)
        ls = np.log(s_nodes)
        out = np.empty((len(scales), 3), dtype=complex)
        for j in range(3):
            out[:, j] = np.interp(np.log(scales), ls, table[:, j].real) + 1j * np.interp(
                np.log(scales), ls, table[:, j].imag
            )
        return np.asarray(out * scales[:, None] ** 3)
    a0, a1 = part.aspect
    a_nodes = np.geomspace(a0, a1, _TABLE_ASPECTS) if a1 > a0 else np.array([a0])
    table2 = np.array(
        [
            [np.diagonal(part.body(s, a).moment_tensor(frequency_hz)) / s**3 for a in a_nodes]
            for s in s_nodes
        ]
    )  # (S, A, 3)
    grid, pts = [], []
    if len(s_nodes) > 1:
        grid.append(np.log(s_nodes))
        pts.append(np.log(scales))
    else:
        table2 = table2[0]
    if len(a_nodes) > 1:
        grid.append(np.log(a_nodes))
        pts.append(np.log(aspects))
    else:
        table2 = table2[..., 0, :] if table2.ndim == 3 else table2[0]
    if not grid:
        vals = np.broadcast_to(table2, (len(scales), 3))
    else:
        interp = RegularGridInterpolator(tuple(grid), table2, method="linear")
        vals = interp(np.stack(pts, axis=1))
    return np.asarray(vals * scales[:, None] ** 3)


def axis_rotation(tilt: NDArray[np.float64], azimuth: NDArray[np.float64]) -> FloatArray:
    """(n, 3, 3) rotations taking object z to the direction tilted by ``tilt`` [rad] from
    vertical towards ``azimuth`` [rad, counter-clockwise from +easting] (as the simulator's
    targets are oriented)."""
    ct, st, ca, sa = np.cos(tilt), np.sin(tilt), np.cos(azimuth), np.sin(azimuth)
    zero, one = np.zeros_like(tilt), np.ones_like(tilt)
    r_tilt = np.stack(
        [
            np.stack([ct, zero, st], -1),
            np.stack([zero, one, zero], -1),
            np.stack([-st, zero, ct], -1),
        ],
        -2,
    )
    r_az = np.stack(
        [
            np.stack([ca, -sa, zero], -1),
            np.stack([sa, ca, zero], -1),
            np.stack([zero, zero, one], -1),
        ],
        -2,
    )
    return np.asarray(r_az @ r_tilt)


@dataclass(frozen=True)
class Library:
    """An ordered collection of :class:`LibraryItem` with unique names."""

    items: tuple[LibraryItem, ...]

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self) -> Iterator[LibraryItem]:
        return iter(self.items)

    def __getitem__(self, name: str) -> LibraryItem:
        for item in self.items:
            if item.name == name:
                return item
        raise KeyError(f"no library item {name!r}; items: {', '.join(self.names)}")

    @property
    def names(self) -> tuple[str, ...]:
        """Item names in order."""
        return tuple(i.name for i in self.items)

    @property
    def threat(self) -> NDArray[np.bool_]:
        """(K,) bool, which items are threats."""
        return np.array([i.threat for i in self.items], dtype=bool)

    def subset(self, names: tuple[str, ...] | list[str]) -> Library:
        """The library restricted to ``names`` (in that order)."""
        return Library(tuple(self[n] for n in names))


# --- reading -------------------------------------------------------------------------------


def _is_number(value: Any) -> bool:
    """A TOML number (not a boolean; integers 64-bit, as TOML has them) that is finite."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    return abs(value) <= 2**63 - 1 if isinstance(value, int) else math.isfinite(value)


def _range(value: Any, where: str, key: str, *, positive: bool = True) -> tuple[float, float]:
    """A [min, max] pair (or one number, a zero-width range) as floats."""
    vals = value if isinstance(value, list) else [value]
    if len(vals) not in (1, 2) or not all(isinstance(v, int | float) for v in vals) or any(
        isinstance(v, bool) or (isinstance(v, int) and not _is_number(v)) for v in vals
    ):
        shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
        raise LibraryError(f"{where}: key {key!r} must be a number or [min, max], got {shown}")
    lo, hi = float(vals[0]), float(vals[-1])
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise LibraryError(f"{where}: key {key!r} must be finite with min <= max, got {value!r}")
    if positive and lo <= 0:
        raise LibraryError(f"{where}: key {key!r} must be positive, got {value!r}")
    return lo, hi


def _part(raw: Mapping[str, Any], where: str, *, diameter_range: bool) -> ItemPart:
    if not isinstance(raw, Mapping):
        raise LibraryError(f"{where}: a part must be a table ([[item.part]])")
    bad = sorted(set(raw) - _PART_KEYS)
    if bad:
        raise LibraryError(
            f"{where}: unknown key {bad[0]!r}; valid keys: {', '.join(sorted(_PART_KEYS))}"
        )
    for key in ("kind", "material", "diameter_m"):
        if key not in raw:
            raise LibraryError(f"{where}: missing key {key!r}")
    kind, material = raw["kind"], raw["material"]
    if not isinstance(kind, str) or kind not in objects.OBJECT_KINDS:
        raise LibraryError(
            f"{where}: key 'kind' = {kind!r} is not one of "
            f"{', '.join(sorted(objects.OBJECT_KINDS))}"
        )
    if not isinstance(material, str) or material not in objects.MATERIALS:
        raise LibraryError(
            f"{where}: key 'material' = {material!r} is not one of "
            f"{', '.join(sorted(objects.MATERIALS))}"
        )
    d = _range(raw["diameter_m"], where, "diameter_m")
    if not diameter_range and d[0] != d[1]:
        raise LibraryError(f"{where}: key 'diameter_m' of a part is one number (use 'scale')")
    aspect = _range(raw["aspect"], where, "aspect") if "aspect" in raw else None
    offset = raw.get("offset_m", 0.0)
    if not _is_number(offset):
        raise LibraryError(f"{where}: key 'offset_m' must be a finite number, got {offset!r}")
    part = ItemPart(str(kind), str(material), d[0], float(offset), aspect)
    # build the extremes now so that a bad combination fails here, naming the entry
    for a in (None,) if aspect is None else aspect:
        for s in (1.0, d[1] / d[0]):
            try:
                part.body(s, a)
            except ValueError as exc:
                raise LibraryError(f"{where}: {exc}") from None
    return part


def _item(raw: Mapping[str, Any], where: str) -> LibraryItem:
    if not isinstance(raw, Mapping):
        raise LibraryError(f"{where}: an [[item]] must be a table")
    name = raw.get("name")
    if not isinstance(name, str) or not name:
        raise LibraryError(f"{where}: missing key 'name' (a non-empty string)")
    where = f"{where} ({name!r})"
    bad = sorted(set(raw) - _ITEM_KEYS)
    if bad:
        raise LibraryError(
            f"{where}: unknown key {bad[0]!r}; valid keys: {', '.join(sorted(_ITEM_KEYS))}"
        )
    threat = raw.get("threat")
    if not isinstance(threat, bool):
        raise LibraryError(f"{where}: key 'threat' must be true or false, got {threat!r}")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise LibraryError(f"{where}: key 'description' must be a string")
    weight = raw.get("weight", 1.0)
    if not (_is_number(weight) and weight > 0):
        raise LibraryError(
            f"{where}: key 'weight' must be a positive finite number, got {weight!r}"
        )
    tilt_deg = _range(raw.get("tilt_deg", [0.0, 90.0]), where, "tilt_deg", positive=False)
    if tilt_deg[0] < 0 or tilt_deg[1] > 180:
        raise LibraryError(f"{where}: key 'tilt_deg' must lie in [0, 180], got {tilt_deg}")
    tilt = (tilt_deg[0] * DEG, tilt_deg[1] * DEG)
    if "part" in raw:
        single = sorted({"kind", "material", "diameter_m", "aspect"} & set(raw))
        if single:
            raise LibraryError(
                f"{where}: key {single[0]!r} belongs in its [[item.part]] tables "
                "when the item has parts"
            )
        raw_parts = raw["part"]
        if not isinstance(raw_parts, list) or not raw_parts:
            raise LibraryError(f"{where}: key 'part' must be a non-empty array of tables")
        parts = tuple(
            _part(p, f"{where}, part {k + 1}", diameter_range=False)
            for k, p in enumerate(raw_parts)
        )
        scale = _range(raw.get("scale", 1.0), where, "scale")
        for s in scale:
            for k, p in enumerate(parts):
                try:
                    p.body(s)
                except ValueError as exc:
                    raise LibraryError(f"{where}, part {k + 1}: {exc}") from None
    else:
        if "scale" in raw:
            raise LibraryError(f"{where}: key 'scale' is for items with parts; give diameter_m")
        single_raw = {k: raw[k] for k in ("kind", "material", "diameter_m", "aspect") if k in raw}
        part = _part(single_raw, where, diameter_range=True)
        d = _range(raw["diameter_m"], where, "diameter_m")
        parts, scale = (part,), (1.0, d[1] / d[0])
    return LibraryItem(name, threat, description, parts, scale, tilt, float(weight))


def _parse(text: str, label: str) -> list[LibraryItem]:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LibraryError(f"{label}: not valid TOML: {exc}") from None
    bad = sorted(set(doc) - {"item"})
    if bad:
        raise LibraryError(f"{label}: unknown top-level key {bad[0]!r}; expected [[item]] tables")
    raw_items = doc.get("item", [])
    if not isinstance(raw_items, list):
        raise LibraryError(f"{label}: 'item' must be an array of tables ([[item]])")
    items = [_item(raw, f"{label}, item {k + 1}") for k, raw in enumerate(raw_items)]
    seen: set[str] = set()
    for it in items:
        if it.name in seen:
            raise LibraryError(f"{label}: item name {it.name!r} appears twice")
        seen.add(it.name)
    return items


def load_library(path: str | Path | None = None) -> Library:
    """The built-in library, merged with a user file.

    Parameters
    ----------
    path : str or Path or None
        A TOML file of ``[[item]]`` tables (layout: the built-in ``library.toml``). Its items
        are appended; an item whose name is already in the built-in library replaces it.
        None: the built-in library alone.

    Raises
    ------
    LibraryError
        A bad entry; the message names the file, the item and the key.
    """
    builtin = _parse(
        resources.files(__package__ or "sweepmap.targets").joinpath(BUILTIN_LIBRARY).read_text(),
        f"built-in {BUILTIN_LIBRARY}",
    )
    items = {it.name: it for it in builtin}
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise LibraryError(f"{p}: cannot read the library file: {exc}") from None
        for it in _parse(text, str(p)):
            items[it.name] = it
    return Library(tuple(items.values()))
