"""The configuration of ``sweepmap process --config FILE``: one TOML file, one section per stage.

Every key is a field of a stage's own settings, with its default there:

* ``[markers]`` -- :class:`sweepmap.markers.detect.MarkerConfig`;
* ``[navigation]`` -- :class:`sweepmap.navigation.config.NavigationConfig`;
* ``[imaging]`` -- :class:`ImagingSettings`;
* ``[targets]`` -- :class:`TargetSettings`.

Values are SI; a field in radians may be given in degrees with the key ``<name>_deg``
(docs/conventions.md: degrees only in files). Arrays become tuples; a field of
``(name, value)`` pairs (``gates``, ``reset_timeout_s``) is a table (``gates = {range =
3.0}``). An unknown section or key, or a value of the wrong type, is an error naming the file,
the section and the key: a typo never passes silently. ``default_config_toml()`` writes every
key with its default (``sweepmap process --print-config``).
"""

from __future__ import annotations

import math
import tomllib
import types
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import tomli_w

from sweepmap.markers.detect import MarkerConfig
from sweepmap.navigation.config import NavigationConfig


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names file, section and key."""


@dataclass(frozen=True)
class ImagingSettings:
    """Settings of the imaging stage (docs/imaging.md).

    Attributes
    ----------
    spacing : float, m -- grid cell (the issue's 5 mm).
    method : str -- "mean" or "weighted" (the thesis' weighted-average gap filling).
    fill_radius : float, m -- largest gap "weighted" fills.
    reference_height : float, m -- head height of the normalised maps.
    max_position_sd : float, m -- samples whose horizontal position 1-sigma has grown by
        more than this over its best value in the session are left out of the maps and make
        a "cannot-analyse" area ("position uncertain", docs/reliability.md).
    area_footprint : float or None, m -- radius of ground a flagged sample makes
        cannot-analyse; None: the head's D radius.
    """

    spacing: float = 0.005
    method: Literal["mean", "weighted"] = "mean"
    fill_radius: float = 0.02
    reference_height: float = 0.10
    max_position_sd: float = 0.05
    area_footprint: float | None = None


@dataclass(frozen=True)
class TargetSettings:
    """Settings of the targets stage (docs/targets.md).

    Attributes
    ----------
    threshold_sigma : float -- detection threshold over the map's noise.
    clutter_v : float, V -- smooth residual floor of the threshold.
    fit_radius : float, m -- samples within it enter a dipole fit.
    merge_radius : float, m -- fits this close found one object.
    release_clutter : bool -- allow "likely-clutter" (held by default, docs/targets.md).
    library : str -- a user library TOML merged with the built-in one ("" for none).
    halo : float, m -- matching radius of the evaluation against truth.
    """

    threshold_sigma: float = 6.0
    clutter_v: float = 0.01
    fit_radius: float = 0.12
    merge_radius: float = 0.04
    release_clutter: bool = False
    library: str = ""
    halo: float = 0.05


@dataclass(frozen=True)
class ProcessConfig:
    """Everything ``sweepmap process`` can be told, by stage."""

    markers: MarkerConfig = field(default_factory=MarkerConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    imaging: ImagingSettings = field(default_factory=ImagingSettings)
    targets: TargetSettings = field(default_factory=TargetSettings)


#: Fields in radians (a ``<name>_deg`` key gives them in degrees).
_RADIANS = {
    "markers": {"max_gain_phase", "max_tilt"},
    "navigation": {
        "yaw_sd",
        "initial_heading",
        "initial_heading_sd",
        "mag_heading_sd",
        "realign_tilt_sd",
        "range_tilt_above_sd",
        "align_dip_tolerance",
    },
}


def load_process_config(path: str | Path) -> ProcessConfig:
    """Read a configuration file; missing sections and keys keep their defaults.

    Raises
    ------
    ConfigError
        Unreadable TOML, an unknown section or key, or a value of the wrong type.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    cfg = ProcessConfig()
    sections = {f.name for f in fields(ProcessConfig)}
    for name, table in raw.items():
        if name not in sections:
            raise ConfigError(
                f"{path}: unknown section [{name}]; expected one of {sorted(sections)}"
            )
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [{name}] must be a table")
        current = getattr(cfg, name)
        cfg = replace(cfg, **{name: _apply(current, table, f"{path} [{name}]", name)})
    return cfg


def _apply(obj: Any, table: dict[str, Any], where: str, section: str) -> Any:
    hints = get_type_hints(type(obj))
    names = {f.name for f in fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in table.items():
        name, scale = key, 1.0
        if key.endswith("_deg") and key[:-4] in _RADIANS.get(section, set()):
            name, scale = key[:-4], math.pi / 180.0
        if name not in names:
            raise ConfigError(f"{where}: unknown key {key!r}; see docs/configuration.md")
        try:
            converted = _convert(value, hints[name])
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where} {key}: {exc}") from None
        if scale != 1.0:
            converted = float(converted) * scale
        changes[name] = converted
    return replace(obj, **changes)


def _convert(value: Any, hint: Any) -> Any:
    """``value`` from TOML as the field's type (numbers, bools, strings, tuples, pairs)."""
    origin = get_origin(hint)
    if origin is Literal:
        if value not in get_args(hint):
            raise ValueError(f"expected one of {list(get_args(hint))}, got {value!r}")
        return value
    if origin in (Union, types.UnionType):
        options = [a for a in get_args(hint) if a is not type(None)]
        errors = []
        for option in options:
            try:
                return _convert(value, option)
            except (TypeError, ValueError) as exc:
                errors.append(str(exc))
        raise TypeError(" or ".join(errors))
    if origin is tuple:
        args = get_args(hint)
        if isinstance(value, dict):  # a table of (name, value) pairs
            if not (args and get_origin(args[0]) is tuple):
                raise TypeError(f"expected an array, got a table {value!r}")
            pair = get_args(args[0])
            return tuple((str(k), _convert(v, pair[1])) for k, v in value.items())
        if not isinstance(value, list):
            raise TypeError(f"expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0]) for v in value)
        if len(args) != len(value):
            raise TypeError(f"expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a) for v, a in zip(value, args, strict=True))
    if hint is bool:
        if not isinstance(value, bool):
            raise TypeError(f"expected true or false, got {value!r}")
        return value
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 2**63 - 1:
        # TOML integers are 64-bit; tomllib reads longer ones, which overflow a float
        raise ValueError("integer too large: TOML integers are 64-bit")
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ValueError(f"expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise TypeError(f"expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported field type {hint!r}")


def default_config_toml() -> str:
    """Every key of every section with its default, as TOML (None-valued keys left out,
    as comments)."""
    out: list[str] = [
        "# sweepmap process --config: every key with its default (SI units; radians, or",
        "# <name>_deg in degrees). Delete what you do not change.",
    ]
    for section in fields(ProcessConfig):
        obj = getattr(ProcessConfig(), section.name)
        table: dict[str, Any] = {}
        unset: list[str] = []
        for f in fields(obj):
            value = getattr(obj, f.name)
            if value is None:
                unset.append(f.name)
            elif f.name in _RADIANS.get(section.name, set()):
                table[f.name + "_deg"] = math.degrees(float(value))
            elif isinstance(value, tuple) and value and isinstance(value[0], tuple):
                table[f.name] = {str(k): v for k, v in value}
            else:
                table[f.name] = list(value) if isinstance(value, tuple) else value
        out.append("")
        out.append(tomli_w.dumps({section.name: table}).rstrip())
        out.extend(f"# {name} = (unset: the stage's own choice)" for name in unset)
    return "\n".join(out) + "\n"


__all__ = [
    "ConfigError",
    "ImagingSettings",
    "ProcessConfig",
    "TargetSettings",
    "default_config_toml",
    "load_process_config",
]
