"""The dig list: ranking, targets.csv (docs/outputs.md) and the ROC figure.

targets.csv holds exactly the columns of :data:`sweepmap.conventions.TARGET_COLUMNS` in
that order, then sweepmap's extras (:data:`EXTRA_COLUMNS`), one row per target in rank order
(rank 1 = dig first). Units SI, positions in the site frame; ``depth`` is of the centre below
``upward = 0``. Missing values (NaN) are written as empty cells.

Ranking (:func:`rank_targets`): by category, then ``p_threat`` descending --

1. "dig" (``p_threat`` descending);
2. "cannot-analyse": the inversion could not characterise them, or (rows with ``area_m2``)
   an area whose data cannot be analysed (:mod:`sweepmap.imaging.quality`), so they are
   unknown and are dug or checked with the dig group, right after it (objects by SNR
   descending, the strongest first, then the areas, largest first);
3. "cannot-decide" (``p_threat`` descending);
4. "likely-clutter" (``p_threat`` descending), last.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray

from sweepmap.conventions import MATERIAL_CLASSES, TARGET_CATEGORIES, TARGET_COLUMNS
from sweepmap.imaging.quality import QualityReport
from sweepmap.targets.evaluate import TargetScore
from sweepmap.types import Targets

__all__ = [
    "EXTRA_COLUMNS",
    "TargetsFileError",
    "plot_roc",
    "rank_targets",
    "read_targets",
    "with_areas",
    "write_targets",
]

#: sweepmap's columns after TARGET_COLUMNS: the brief's extras, then what a round trip needs.
EXTRA_COLUMNS: Final = (
    "snr",
    "polarizability_re",
    "polarizability_im",
    "label",
    "fit_rmse",
    "polarizability_sd",
    "principal_1_re",
    "principal_1_im",
    "principal_2_re",
    "principal_2_im",
    "principal_3_re",
    "principal_3_im",
    "area_m2",
)
_GROUP: Final = {
    TARGET_CATEGORIES[0]: 0,  # dig
    TARGET_CATEGORIES[3]: 1,  # cannot-analyse: unknown, dug with the dig group
    TARGET_CATEGORIES[1]: 2,  # cannot-decide
    TARGET_CATEGORIES[2]: 3,  # likely-clutter
}


class TargetsFileError(ValueError):
    """A targets.csv that cannot be read; the message names the file, the row and the column."""


def _select(t: Targets, rows: NDArray[np.intp]) -> Targets:
    return Targets(**{name: getattr(t, name)[rows] for name in t.__dataclass_fields__})


def rank_targets(targets: Targets) -> Targets:
    """The targets in dig order (see the module docstring); ids are kept.

    Parameters
    ----------
    targets : Targets -- in any order.

    Returns
    -------
    Targets -- row 0 is rank 1.
    """
    unknown = [c for c in np.unique(targets.category) if c not in _GROUP]
    if unknown:
        raise ValueError(f"unknown categories {unknown}; expected {TARGET_CATEGORIES}")
    group = np.array([_GROUP[c] for c in targets.category], dtype=np.int64)
    p = np.where(np.isfinite(targets.p_threat), targets.p_threat, 1.0)
    snr = np.where(np.isfinite(targets.snr), targets.snr, 0.0)
    is_area = np.isfinite(targets.area_m2)
    key2 = np.where(group == _GROUP[TARGET_CATEGORIES[3]], -snr, -p)
    key2 = np.where(is_area, -targets.area_m2, key2)  # areas: largest first
    # last key is primary: the group, then objects before areas, then key2
    order = np.lexsort((np.arange(len(group)), key2, is_area, group))
    return _select(targets, order)


def _fmt(v: float) -> str:
    return "" if not math.isfinite(v) else repr(float(v))


def write_targets(targets: Targets, path: str | Path) -> Path:
    """Write targets.csv (columns TARGET_COLUMNS then EXTRA_COLUMNS), rows in rank order.

    Parameters
    ----------
    targets : Targets -- in rank order (:func:`rank_targets`).
    path : str or Path -- the file (its parent must exist).

    Returns
    -------
    Path
    """
    p = Path(path)
    pos, sd = targets.position_n, targets.position_sd_n
    with p.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*TARGET_COLUMNS, *EXTRA_COLUMNS])
        for i in range(len(targets)):
            pr = targets.principal[i]
            w.writerow(
                [
                    str(targets.target_id[i]),
                    str(i + 1),
                    _fmt(pos[i, 0]),
                    _fmt(pos[i, 1]),
                    _fmt(-pos[i, 2]),
                    _fmt(sd[i, 0]),
                    _fmt(sd[i, 1]),
                    _fmt(sd[i, 2]),
                    str(targets.material[i]),
                    _fmt(targets.diameter[i]),
                    _fmt(targets.p_threat[i]),
                    str(targets.category[i]),
                    _fmt(targets.snr[i]),
                    _fmt(targets.polarizability[i].real),
                    _fmt(targets.polarizability[i].imag),
                    str(targets.label[i]),
                    _fmt(targets.fit_rmse[i]),
                    _fmt(targets.polarizability_sd[i]),
                    *(_fmt(getattr(pr[k], part)) for k in range(3) for part in ("real", "imag")),
                    _fmt(targets.area_m2[i]),
                ]
            )
    return p


def read_targets(path: str | Path) -> Targets:
    """Read a targets.csv written by :func:`write_targets` (rows sorted by ``rank``).

    Extra columns that are absent (a file with TARGET_COLUMNS only) read as NaN / "".

    Raises
    ------
    TargetsFileError (a ValueError) -- unreadable or not UTF-8, a required column missing or
        repeated, a row with the wrong number of fields, a cell that is not a number (or is
        infinite), no rank, an empty or repeated target_id, a category or material that is
        not one of docs/outputs.md's; the message names the file, the 0-based data row and
        the column.
    """
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, [])
            body = [(i, r) for i, r in enumerate(reader) if r]  # blank lines are skipped
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise TargetsFileError(f"{p}: cannot be read ({exc})") from None
    missing = [c for c in TARGET_COLUMNS if c not in header]
    if missing:
        raise TargetsFileError(f"{p}: missing column {missing[0]!r}")
    repeated = sorted({c for c in header if header.count(c) > 1})
    if repeated:
        raise TargetsFileError(f"{p}: column {repeated[0]!r} appears twice")
    for i, r in body:
        if len(r) != len(header):
            raise TargetsFileError(f"{p}: row {i} has {len(r)} fields, the header {len(header)}")
    rows = [dict(zip(header, r, strict=True)) for _, r in body]

    def num(name: str) -> NDArray[np.float64]:
        out = np.full(len(rows), math.nan)
        for k, r in enumerate(rows):
            cell = r.get(name, "").strip()
            if not cell:
                continue  # a missing value (NaN)
            try:
                out[k] = float(cell)
            except ValueError:
                raise TargetsFileError(
                    f"{p}: row {body[k][0]}, column {name!r}: {cell[:40]!r} is not a number"
                ) from None
            if math.isinf(out[k]):
                raise TargetsFileError(f"{p}: row {body[k][0]}, column {name!r}: {cell!r}")
        return out

    def text(name: str, choices: tuple[str, ...] = ()) -> NDArray[np.str_]:
        values = [r.get(name) or "" for r in rows]
        for k, v in enumerate(values):
            if choices and v not in choices:
                raise TargetsFileError(
                    f"{p}: row {body[k][0]}, column {name!r}: {v[:40]!r} is not one of "
                    f"{', '.join(choices)}"
                )
        return np.array(values, dtype=str)

    rank = num("rank")
    if np.any(np.isnan(rank)):
        raise TargetsFileError(f"{p}: row {body[int(np.argmax(np.isnan(rank)))][0]} has no rank")
    ids = [r["target_id"] for r in rows]
    if any(not i for i in ids) or len(set(ids)) != len(ids):
        raise TargetsFileError(f"{p}: target_id must be non-empty and unique")
    order = np.argsort(rank, kind="stable")
    pos = np.stack([num("easting"), num("northing"), -num("depth")], axis=1)
    sd = np.stack([num("sd_easting"), num("sd_northing"), num("sd_depth")], axis=1)
    principal = np.stack(
        [num(f"principal_{k}_re") + 1j * num(f"principal_{k}_im") for k in (1, 2, 3)], axis=1
    )
    t = Targets(
        target_id=text("target_id"),
        position_n=pos,
        position_sd_n=sd,
        polarizability=num("polarizability_re") + 1j * num("polarizability_im"),
        polarizability_sd=num("polarizability_sd"),
        principal=principal,
        snr=num("snr"),
        material=text("material", MATERIAL_CLASSES),
        diameter=num("diameter"),
        p_threat=num("p_threat"),
        category=text("category", TARGET_CATEGORIES),
        label=text("label"),
        fit_rmse=num("fit_rmse"),
        area_m2=num("area_m2"),
    )
    return _select(t, order)


def plot_roc(score: TargetScore, path: str | Path) -> Path:
    """PNG of the ROC of ``p_threat`` (threat versus clutter) with the operating point.

    Parameters
    ----------
    score : TargetScore -- from :func:`sweepmap.targets.evaluate.score_targets`.
    path : str or Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fpr = np.asarray(score.roc_fpr)
    tpr = np.asarray(score.roc_tpr)
    auc = float(score.auc)
    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=120)
    if len(fpr):
        ax.step(np.r_[fpr, 1.0], np.r_[tpr, 1.0], where="post", label=f"p_threat, AUC {auc:.3f}")
    rec = float(score.threat_recall)
    rej = float(score.clutter_rejection)
    if math.isfinite(rec) and math.isfinite(rej):
        ax.plot(1.0 - rej, rec, "o", color="C3", label="dig categories (likely-clutter rule)")
    ax.plot([0, 1], [0, 1], ":", color="0.6", lw=1)
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("false positive rate (clutter kept)")
    ax.set_ylabel("true positive rate (threat recall)")
    ax.set_title(f"ROC: {score.n_threat} threats, {score.n_clutter} clutter (matched)")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p)
    plt.close(fig)
    return p


def with_areas(targets: Targets, areas: QualityReport) -> Targets:
    """The dig list with a "cannot-analyse" row per problem area, re-ranked.

    Each area (:func:`sweepmap.imaging.quality.problem_areas`) becomes a row whose
    ``target_id`` is the area's id, position its centroid (depth NaN), ``area_m2`` its area and
    ``label`` its reason; the object rows are kept unchanged, so no anomaly is ever lost.
    ``cannot_analyse.csv`` holds the outlines.

    Parameters
    ----------
    targets : Targets -- the characterised objects.
    areas : QualityReport

    Returns
    -------
    Targets -- objects and areas, in rank order.
    """
    k = len(areas.areas)
    if k == 0:
        return rank_targets(targets)
    nan = np.full(k, np.nan)
    centroid = np.array([a.centroid_n for a in areas.areas], float).reshape(k, 2)
    rows = Targets(
        target_id=np.array([a.area_id for a in areas.areas], dtype=str),
        position_n=np.column_stack([centroid, nan]),
        position_sd_n=np.full((k, 3), np.nan),
        polarizability=np.full(k, np.nan, dtype=complex),
        polarizability_sd=nan,
        principal=np.full((k, 3), np.nan, dtype=complex),
        snr=nan,
        material=np.full(k, "unknown", dtype=object).astype(str),
        diameter=nan,
        p_threat=nan,
        category=np.full(k, TARGET_CATEGORIES[3], dtype=object).astype(str),
        label=np.array([f"area: {a.reason}" for a in areas.areas], dtype=str),
        fit_rmse=nan,
        area_m2=np.array([a.area_m2 for a in areas.areas], float),
    )
    both = Targets(
        **{
            name: np.concatenate([getattr(targets, name), getattr(rows, name)])
            for name in targets.__dataclass_fields__
        }
    )
    return rank_targets(both)
