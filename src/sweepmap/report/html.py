"""report.html: one self-contained page summarising a processing run.

The page is built from the files in the output directory only (docs/outputs.md); each part
whose input is missing says "not available" instead. Every image is an embedded base64 PNG
data URI and the style sheet is inline, so the file opens offline and can be mailed as is:
it references no external resource and runs no script.
"""

from __future__ import annotations

import base64
import html
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, PathPatch
from matplotlib.path import Path as MplPath
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from sweepmap.conventions import TARGET_COLUMNS
from sweepmap.report._inputs import (
    MAP_VARIABLES,
    MARKER_FIXES_CSV,
    NAV_STATUS_CSV,
    TARGETS_CSV,
    TRAJECTORY_CSV,
    column,
    grid_spacing,
    marker_plots,
    read_maps,
    read_problem_areas,
    read_run,
    read_table,
)
from sweepmap.report.coach import coach, coaching_text, coverage, sweep_metrics
from sweepmap.report.gis import CATEGORY_COLOURS
from sweepmap.targets.evaluate import roc_curve as evaluate_roc
from sweepmap.types import FloatArray, SiteConfig, Truth

#: Interval [s] between the 2-sigma ellipses drawn along the trajectory.
ELLIPSE_INTERVAL_S = 1.0
#: Matching radius [m] of an estimated target to a truth target (horizontal).
MATCH_RADIUS_M = 0.05

_CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 70em; color: #222; }
h1 { border-bottom: 2px solid #444; }
h2 { border-bottom: 1px solid #aaa; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: right; }
th { background: #eee; }
td.text { text-align: left; }
p.na { color: #888; font-style: italic; }
img { max-width: 100%; }
.advice li { margin: 0.3em 0; }
.score { font-size: 1.6em; font-weight: bold; }
"""


# --- ROC ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RocCurve:
    """Receiver operating characteristic of scores against binary labels.

    Attributes
    ----------
    fpr, tpr : (K,) float -- false- and true-positive rates, from (0, 0) to (1, 1).
    thresholds : (K,) float -- score thresholds (``score >= threshold`` is called positive);
        the first is +inf.
    auc : float -- area under the curve (trapezoidal); NaN without both classes.
    """

    fpr: FloatArray
    tpr: FloatArray
    thresholds: FloatArray
    auc: float


def roc_curve(scores: ArrayLike, labels: ArrayLike) -> RocCurve:
    """ROC of ``scores`` (higher = more likely positive) for boolean ``labels``, with its AUC:
    :func:`sweepmap.targets.evaluate.roc_curve`, scores that are not finite ranked last.

    Ties are handled as one threshold step (a diagonal segment), so the AUC equals the
    Mann-Whitney probability ``P(s_pos > s_neg) + P(s_pos = s_neg) / 2``; it and the rates
    of a class that is absent are NaN.
    """
    s = np.asarray(scores, dtype=float)
    y = np.asarray(labels, dtype=bool)
    finite = np.isfinite(s)
    low = float(np.min(s[finite])) - 1.0 if finite.any() else 0.0
    thresholds, tpr, fpr = evaluate_roc(np.where(finite, s, low), y)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if not n_pos:
        tpr = np.r_[0.0, np.full(tpr.size - 1, np.nan)]
    if not n_neg:
        fpr = np.r_[0.0, np.full(fpr.size - 1, np.nan)]
    auc = float(np.trapezoid(tpr, fpr)) if n_pos and n_neg else math.nan
    return RocCurve(fpr=fpr, tpr=tpr, thresholds=thresholds, auc=auc)


@dataclass(frozen=True)
class TruthMatch:
    """Estimated targets matched to the truth (a simulated session).

    Attributes
    ----------
    p_threat : (N,) float -- of every estimated target.
    threat : (N,) bool -- the matched truth target is a threat (unmatched: False, a false
        alarm).
    truth_id : (N,) str -- the matched truth target ("" when none).
    n_truth_threats : int
    n_missed_threats : int -- truth threats no estimated target was matched to.
    """

    p_threat: FloatArray
    threat: NDArray[np.bool_]
    truth_id: NDArray[np.str_]
    n_truth_threats: int
    n_missed_threats: int


def match_truth(targets: pd.DataFrame, truth: Truth, radius: float = MATCH_RADIUS_M) -> TruthMatch:
    """Match each estimated target to the nearest truth target within ``radius`` [m]
    (horizontal; one estimate per truth target, the nearest estimate wins)."""
    from scipy.spatial import cKDTree

    est = np.column_stack([column(targets, "easting"), column(targets, "northing")])
    tt = truth.targets
    truth_id = np.full(len(est), "", dtype=object)
    threat = np.zeros(len(est), dtype=bool)
    if tt and len(est):
        pos = np.array([[t.easting, t.northing] for t in tt])
        dist, idx = cKDTree(pos).query(est, distance_upper_bound=radius)
        taken: set[int] = set()
        for k in np.argsort(dist):
            if np.isfinite(dist[k]) and int(idx[k]) not in taken:
                taken.add(int(idx[k]))
                truth_id[k] = tt[int(idx[k])].id
                threat[k] = tt[int(idx[k])].threat
    matched = set(truth_id[truth_id != ""])
    threats = [t.id for t in tt if t.threat]
    return TruthMatch(
        p_threat=column(targets, "p_threat"),
        threat=threat,
        truth_id=truth_id.astype(str),
        n_truth_threats=len(threats),
        n_missed_threats=sum(1 for t in threats if t not in matched),
    )


# --- HTML helpers ---------------------------------------------------------------------------
def _fig_uri(fig: Figure) -> str:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _img(uri: str, alt: str) -> str:
    return f'<img src="{uri}" alt="{html.escape(alt)}">'


def _na(what: str, why: str) -> str:
    return f'<p class="na">{html.escape(what)} not available: {html.escape(why)}.</p>'


def _table(header: list[str], rows: list[list[Any]], row_styles: list[str] | None = None) -> str:
    out = ["<table>", "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"]
    for i, row in enumerate(rows):
        style = f' style="{row_styles[i]}"' if row_styles and row_styles[i] else ""
        cells = []
        for v in row:
            if isinstance(v, float | np.floating):
                cells.append(f"<td>{float(v):.4g}</td>")
            elif isinstance(v, int | np.integer):
                cells.append(f"<td>{int(v)}</td>")
            else:
                cells.append(f'<td class="text">{html.escape(str(v))}</td>')
        out.append(f"<tr{style}>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def map_extent(maps: xr.Dataset) -> tuple[float, float, float, float]:
    e = np.asarray(maps["easting"], dtype=float)
    n = np.asarray(maps["northing"], dtype=float)
    de, dn = grid_spacing(maps)
    return (e.min() - de / 2, e.max() + de / 2, n.min() - dn / 2, n.max() + dn / 2)


def map_array(maps: xr.Dataset, name: str) -> np.ma.MaskedArray:
    """A map variable as (northing ascending, easting ascending) masked outside the mask."""
    da = maps[name].transpose("northing", "easting").sortby("northing").sortby("easting")
    data = np.asarray(da, dtype=float)
    bad = ~np.isfinite(data)
    if "mask" in maps:
        m = maps["mask"].transpose("northing", "easting").sortby("northing").sortby("easting")
        bad |= ~np.asarray(m, dtype=bool)
    return np.ma.masked_array(data, mask=bad)


# --- sections -------------------------------------------------------------------------------
def _summary(run: dict[str, Any] | None) -> str:
    if run is None:
        return _na("The run summary (run.json)", "run.json is missing")
    parts = [
        f"<p>sweepmap {html.escape(str(run.get('sweepmap', '?')))}, session "
        f"<code>{html.escape(str(run.get('session', '?')))}</code>, "
        f"{float(run.get('seconds', math.nan)):.1f} s of processing before the report.</p>"
    ]
    stages = run.get("stages", {})
    parts.append(_table(["stage", "status"], [[k, v] for k, v in stages.items()]))
    acc = run.get("accuracy_against_truth") or {}
    if acc:
        parts.append("<p>Accuracy against the simulator's truth:</p>")
        parts.append(_table(["quantity", "value"], [[k, float(v)] for k, v in acc.items()]))
    findings = run.get("findings", [])
    parts.append(f"<p>{len(findings)} finding(s) in the input (findings.txt).</p>")
    return "\n".join(parts)


def _draw_areas(ax: Any, areas: list[dict[str, Any]] | None) -> None:
    """The cannot-analyse areas as grey hatched outlines, labelled with their ids."""
    for k, a in enumerate(areas or []):
        poly = a["polygon"]
        for part in getattr(poly, "geoms", [poly]):
            rings = [np.asarray(part.exterior.coords)] + [
                np.asarray(r.coords) for r in part.interiors
            ]
            verts = np.concatenate(rings)
            codes = np.concatenate(
                [[MplPath.MOVETO] + [MplPath.LINETO] * (len(r) - 2) + [MplPath.CLOSEPOLY]
                 for r in rings]
            )
            ax.add_patch(
                PathPatch(
                    MplPath(verts, codes),
                    facecolor="none",
                    edgecolor="#555555",
                    hatch="///",
                    lw=1.0,
                    label="cannot analyse" if k == 0 and part is poly else None,
                )
            )
        ax.annotate(str(a["area_id"]), (a["easting"], a["northing"]), color="#333333", fontsize=9)


def _trajectory_plot(
    traj: pd.DataFrame | None,
    maps: xr.Dataset | None,
    fixes: pd.DataFrame | None,
    targets: pd.DataFrame | None,
    truth: Truth | None,
    areas: list[dict[str, Any]] | None = None,
) -> str:
    if traj is None:
        return _na("The trajectory", "trajectory.csv is missing")
    e, n = column(traj, "easting"), column(traj, "northing")
    span_e = float(np.nanmax(e) - np.nanmin(e)) if len(e) else 1.0
    span_n = float(np.nanmax(n) - np.nanmin(n)) if len(n) else 1.0
    wide = span_e > 3.0 * max(span_n, 1e-6)  # a pinpoint strip: a wide, short figure
    # a strip's height follows its aspect (plus room for the colour bar and legend below)
    height = min(6.0, 11.0 * max(span_n, 1e-6) / max(span_e, 1e-6) + 2.6) if wide else 5.5
    fig = Figure(figsize=(12, height) if wide else (9, 5.5), layout="constrained")
    ax = fig.add_subplot()
    if maps is not None and "magnitude" in maps:
        im = ax.imshow(
            map_array(maps, "magnitude"),
            origin="lower",
            extent=map_extent(maps),
            cmap="viridis",
            interpolation="nearest",
        )
        if wide:  # under the strip, as wide as it
            fig.colorbar(im, ax=ax, label="|signal| [V]", location="bottom", shrink=0.5, pad=0.02)
        else:
            fig.colorbar(im, ax=ax, label="|signal| [V]", shrink=0.9, pad=0.01)
    ax.plot(e, n, color="k", lw=0.4, alpha=0.6, label="coil centre")
    if truth is not None:
        tp = truth.trajectory.position_n
        ax.plot(tp[:, 0], tp[:, 1], color="tab:red", lw=0.3, alpha=0.5, label="truth")
    if "sd_easting" in traj and "sd_northing" in traj:
        t = column(traj, "time")
        rows = np.flatnonzero(np.diff(np.floor((t - t[0]) / ELLIPSE_INTERVAL_S), prepend=-1))
        sde, sdn = column(traj, "sd_easting"), column(traj, "sd_northing")
        for k in rows:
            ax.add_patch(
                Ellipse(
                    (e[k], n[k]), 4 * sde[k], 4 * sdn[k], fill=False, color="tab:orange", lw=0.8
                )
            )
        ax.plot([], [], color="tab:orange", label=f"2-sigma every {ELLIPSE_INTERVAL_S:g} s")
    if fixes is not None and len(fixes):
        ax.plot(
            column(fixes, "easting"), column(fixes, "northing"), "b^", ms=5, label="marker fixes"
        )
    _draw_areas(ax, areas)
    if targets is not None and "area_m2" in targets:
        targets = targets[~np.isfinite(column(targets, "area_m2"))]  # drawn as areas
    if targets is not None and len(targets):
        te, tn = column(targets, "easting"), column(targets, "northing")
        ax.plot(te, tn, "+", color="magenta", ms=11, mew=2, label="targets")
        ranks = targets["rank"] if "rank" in targets else pd.Series(range(1, len(targets) + 1))
        for j in range(len(targets)):
            ax.annotate(str(ranks.iloc[j]), (te[j], tn[j]), color="magenta", fontsize=9)
    if truth is not None and truth.targets:
        ax.plot(
            [t.easting for t in truth.targets],
            [t.northing for t in truth.targets],
            "rx",
            ms=7,
            label="truth targets",
        )
    ax.set_aspect("equal")
    ax.set_xlabel("easting [m]")
    ax.set_ylabel("northing [m]")
    if wide:  # beside the strip, where it hides nothing
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    else:
        ax.legend(fontsize=7, loc="upper right")
    note = "" if maps is not None else _na("The magnitude map under it", "maps.nc is missing")
    return _img(_fig_uri(fig), "trajectory over the magnitude map") + note


def _marker_section(out_dir: Path) -> str:
    plots = marker_plots(out_dir)
    if not plots:
        return _na("Marker detection plots", "no markers/detection_*.png")
    parts = []
    for p in plots:
        uri = "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode("ascii")
        parts.append(f"<p>{html.escape(p.name)}</p>" + _img(uri, p.name))
    return "\n".join(parts)


def _maps_section(maps: xr.Dataset | None) -> str:
    if maps is None:
        return _na("The maps", "maps.nc is missing")
    names = [v for v in MAP_VARIABLES if v in maps]
    if not names:
        return _na("The maps", "maps.nc has none of " + ", ".join(MAP_VARIABLES))
    fig = Figure(figsize=(10, 3.2 * math.ceil(len(names) / 2)))
    for k, name in enumerate(names):
        ax = fig.add_subplot(math.ceil(len(names) / 2), 2, k + 1)
        cmap = "twilight" if name == "phase" else ("viridis" if name == "magnitude" else "RdBu_r")
        data = map_array(maps, name)
        kw: dict[str, Any] = {}
        if name in ("re", "im") and data.count():
            lim = float(np.abs(data).max())
            kw = {"vmin": -lim, "vmax": lim}
        elif name == "phase":
            kw = {"vmin": -math.pi, "vmax": math.pi}
        im = ax.imshow(
            data, origin="lower", extent=map_extent(maps), cmap=cmap, interpolation="nearest", **kw
        )
        fig.colorbar(im, ax=ax, label=f"{name} [{MAP_VARIABLES[name]}]")
        ax.set_title(name)
        ax.set_aspect("equal")
        ax.set_xlabel("easting [m]")
        ax.set_ylabel("northing [m]")
    fig.tight_layout()
    return _img(_fig_uri(fig), "maps")


def _dig_list(targets: pd.DataFrame | None) -> str:
    if targets is None:
        return _na("The dig list", "targets.csv is missing")
    if not len(targets):
        return "<p>The targets stage found no target.</p>"
    t = targets.sort_values("rank") if "rank" in targets else targets
    cols = [c for c in TARGET_COLUMNS if c in t] + [c for c in t.columns if c not in TARGET_COLUMNS]
    styles = []
    for cat in t.get("category", pd.Series([""] * len(t))):
        colour = CATEGORY_COLOURS.get(str(cat))
        styles.append(f"background: {colour}40" if colour else "")
    rows = [[row[c] for c in cols] for _, row in t.iterrows()]
    legend = ", ".join(
        f'<span style="background: {c}40">{html.escape(k)}</span>'
        for k, c in CATEGORY_COLOURS.items()
    )
    return f"<p>Rank order; lengths in m. Categories: {legend}.</p>" + _table(cols, rows, styles)


def _nav_section(status: pd.DataFrame | None) -> str:
    if status is None:
        return _na("The navigation's innovation tests", "nav_status.csv is missing")
    used = status[status["status"] >= 0]
    if not len(used):
        return "<p>The filter considered no aiding measurement.</p>"
    sources = list(dict.fromkeys(used["source"]))
    rows = []
    for s in sources:
        r = used[used["source"] == s]
        n_rej = int((r["status"] == 0).sum())
        rows.append(
            [
                s,
                len(r),
                int((r["status"] >= 1).sum()),
                n_rej,
                n_rej / len(r),
                float(np.nanmedian(r["test_ratio"])),
            ]
        )
    table = _table(
        ["source", "considered", "fused", "rejected", "fraction rejected", "median test ratio"],
        rows,
    )
    ncol = min(3, len(sources))
    nrow = math.ceil(len(sources) / ncol)
    fig = Figure(figsize=(10, 2.6 * nrow))
    for k, s in enumerate(sources):
        ax = fig.add_subplot(nrow, ncol, k + 1)
        r = np.asarray(used.loc[used["source"] == s, "test_ratio"], dtype=float)
        r = r[np.isfinite(r) & (r > 0)]
        if r.size:
            ax.hist(np.log10(r), bins=30, color="tab:blue")
        ax.axvline(0.0, color="tab:red", lw=1)
        ax.set_title(s, fontsize=9)
        ax.set_xlabel("log10 test ratio (> 0 rejected)", fontsize=8)
    fig.tight_layout()
    return table + _img(_fig_uri(fig), "innovation test ratios per source")


def _height_speed(traj: pd.DataFrame | None) -> str:
    if traj is None:
        return _na("Head height and speed", "trajectory.csv is missing")
    t = column(traj, "time")
    e, n = column(traj, "easting"), column(traj, "northing")
    speed = np.hypot(np.gradient(e, t), np.gradient(n, t))
    if "height" in traj:
        height, what = column(traj, "height"), "height above the ground"
    else:
        height, what = column(traj, "upward"), "upward (above the mean ground surface)"
    fig = Figure(figsize=(10, 3))
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    ax1.hist(height[np.isfinite(height)] * 100, bins=40, color="tab:green")
    ax1.set_xlabel(f"coil-centre {what} [cm]")
    ax2.hist(speed[np.isfinite(speed)], bins=40, color="tab:purple")
    ax2.set_xlabel("horizontal speed [m/s]")
    fig.tight_layout()
    return _img(_fig_uri(fig), "head height and speed histograms")


def _cannot_analyse_section(
    areas: list[dict[str, Any]] | None, run: dict[str, Any] | None
) -> str:
    if areas is None:
        return _na("Cannot-analyse areas", "cannot_analyse.csv cannot be read")
    imaging = ((run or {}).get("details") or {}).get("imaging") or {}
    quality = imaging.get("cannot_analyse") or {}
    unpositioned = quality.get("unpositioned") or []
    parts = []
    if not areas:
        parts.append(
            "<p>No area of the survey is flagged: every detector sample was positioned, "
            "unsaturated and finite, with its position known to the imaging stage's limit.</p>"
        )
    else:
        total = sum(float(a["area_m2"]) for a in areas)
        parts.append(
            f"<p>{len(areas)} area(s), {total:.3f} m^2 in all, cannot be analysed: the ground "
            "under the head there was not imaged reliably. Check them by hand; they are the "
            "cannot-analyse rows of the dig list whose id starts with A "
            "(docs/reliability.md).</p>"
        )
        rows = [
            [a["area_id"], a["reason"], f"{float(a['area_m2']):.4f}", a["n_samples"],
             f"{float(a['t_start']):.2f}-{float(a['t_end']):.2f}"]
            for a in areas
        ]
        parts.append(_table(["area", "reason", "m^2", "samples", "time [s]"], rows))
    if unpositioned:
        n = sum(int(u[2]) for u in unpositioned)
        spans = ", ".join(f"{float(u[0]):.2f}-{float(u[1]):.2f} s" for u in unpositioned[:10])
        more = " ..." if len(unpositioned) > 10 else ""
        parts.append(
            f"<p>{n} detector sample(s) have no position at all (outside the navigation): "
            f"{spans}{more}. They are flagged in the samples, not imaged.</p>"
        )
    return "\n".join(parts)


def _coverage_section(maps: xr.Dataset | None) -> str:
    if maps is None:
        return _na("Coverage", "maps.nc is missing")
    if "mask" not in maps:
        return _na("Coverage", "maps.nc has no mask")
    mask = np.asarray(
        maps["mask"].transpose("northing", "easting").sortby("northing").sortby("easting"),
        dtype=bool,
    )
    de, dn = grid_spacing(maps)
    cov = coverage(mask, de * dn)
    holes = ndimage.binary_fill_holes(mask) & ~mask
    img = np.where(holes, 2, mask.astype(int))
    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot()
    ax.imshow(
        img,
        origin="lower",
        extent=map_extent(maps),
        cmap=ListedColormap(["#ffffff", "#9ecae1", "#d62728"]),
        vmin=0,
        vmax=2,
        interpolation="nearest",
    )
    ax.set_aspect("equal")
    ax.set_title("covered (blue), gaps inside the swept area (red)")
    ax.set_xlabel("easting [m]")
    ax.set_ylabel("northing [m]")
    text = (
        f"<p>Covered {cov.covered_area_m2:.3f} m^2, {cov.fraction * 100:.1f} % of the swept "
        f"area; {cov.gap_count} gap(s), {cov.gap_area_m2 * 1e4:.0f} cm^2 in all.</p>"
    )
    return text + _img(_fig_uri(fig), "coverage")


def _roc_section(targets: pd.DataFrame | None, truth: Truth | None) -> str:
    if truth is None:
        return _na("The ROC", "there is no truth (a real session)")
    if targets is None:
        return _na("The ROC", "targets.csv is missing")
    m = match_truth(targets, truth)
    roc = roc_curve(m.p_threat, m.threat)
    found = m.n_truth_threats - m.n_missed_threats
    text = (
        f"<p>{len(m.p_threat)} estimated targets, matched to the truth within "
        f"{MATCH_RADIUS_M * 100:.0f} cm: {int(m.threat.sum())} threats, "
        f"{int((~m.threat).sum())} clutter or false alarms. {found} of {m.n_truth_threats} "
        f"truth threats found. AUC (p_threat, threat vs clutter) = {roc.auc:.3f}.</p>"
    )
    if not math.isfinite(roc.auc):
        return text + "<p>The ROC needs both threats and clutter among the matches.</p>"
    fig = Figure(figsize=(4.5, 4.5))
    ax = fig.add_subplot()
    ax.plot(roc.fpr, roc.tpr, "o-", ms=3)
    ax.plot([0, 1], [0, 1], color="0.7", lw=0.8, ls="--")
    ax.set_xlabel("false-positive rate (clutter dug)")
    ax.set_ylabel("true-positive rate (threats dug)")
    ax.set_title(f"ROC, AUC = {roc.auc:.3f}")
    return text + _img(_fig_uri(fig), "ROC")


def _coaching_section(traj: pd.DataFrame | None, maps: xr.Dataset | None) -> str:
    if traj is None or len(traj) < 3:
        return _na("Coaching", "trajectory.csv is missing")
    metrics = sweep_metrics(traj, maps=maps)
    result = coach(metrics)
    items = "".join(f"<li>{html.escape(a)}</li>" for a in result.advice)
    comps = _table(["component", "score (0-1)"], [[k, v] for k, v in result.components.items()])
    detail = html.escape(coaching_text(metrics, result).split("Measured", 1)[-1])
    return (
        f'<p class="score">Sweep score {result.score:.0f} / 100</p>'
        f'<ul class="advice">{items}</ul>{comps}<pre>Measured{detail}</pre>'
    )


def _gis_section(out_dir: Path, site: SiteConfig | None) -> str:
    if site is None:
        return _na("GIS exports", "the site is not geo-referenced")
    names = ["targets.gpkg", "targets.geojson", "targets_wgs84.csv", "targets.kml"]
    names += [f"maps_{v}.tif" for v in MAP_VARIABLES]
    present = [f for f in names if (Path(out_dir) / f).exists()]
    head = (
        f"<p>Site origin {math.degrees(site.latitude):.7f} N, "
        f"{math.degrees(site.longitude):.7f} E, {site.altitude_m:.1f} m (WGS 84); +northing "
        f"{math.degrees(site.azimuth):.2f} deg clockwise from true north.</p>"
    )
    if not present:
        return head + _na("GIS files", "none written in this directory")
    return head + "<p>Files: " + ", ".join(f"<code>{html.escape(f)}</code>" for f in present)


def write_report(
    out_dir: Path,
    *,
    site: SiteConfig | None = None,
    truth: Truth | None = None,
    title: str = "",
) -> Path:
    """Write ``out_dir/report.html``: one self-contained page of the run in ``out_dir``.

    Sections: summary (run.json stages, accuracy), coaching, trajectory over the magnitude
    map with 2-sigma ellipses, marker detection plots, maps (magnitude, phase, re, im), the
    dig list, the cannot-analyse areas, the navigation's innovation test ratios per source,
    head height and speed histograms, coverage gaps, the ROC (when ``truth`` is given) and
    the GIS exports.
    A section whose input file is missing says "not available".

    Parameters
    ----------
    out_dir : Path
        The output directory of ``sweepmap process`` (docs/outputs.md).
    site : SiteConfig, optional
        The geo-reference, listed with the GIS files.
    truth : Truth, optional
        A simulated session's truth: the truth trajectory and targets are drawn and the ROC
        of ``p_threat`` is computed from the targets matched within ``MATCH_RADIUS_M``.
    title : str
        Page title (default: "sweepmap report").

    Returns
    -------
    Path
        The report's path.
    """
    out_dir = Path(out_dir)
    run = read_run(out_dir)
    traj = read_table(out_dir, TRAJECTORY_CSV)
    fixes = read_table(out_dir, MARKER_FIXES_CSV)
    status = read_table(out_dir, NAV_STATUS_CSV)
    targets = read_table(out_dir, TARGETS_CSV)
    maps = read_maps(out_dir)
    areas = read_problem_areas(out_dir)
    title = title or "sweepmap report"
    sections = [
        ("summary", "Summary", _summary(run)),
        ("coaching", "Operator coaching", _coaching_section(traj, maps)),
        ("trajectory", "Trajectory", _trajectory_plot(traj, maps, fixes, targets, truth, areas)),
        ("markers", "Marker detections", _marker_section(out_dir)),
        ("maps", "Maps", _maps_section(maps)),
        ("dig-list", "Dig list", _dig_list(targets)),
        ("cannot-analyse", "Cannot-analyse areas", _cannot_analyse_section(areas, run)),
        ("navigation", "Navigation: innovation tests", _nav_section(status)),
        ("height-speed", "Head height and speed", _height_speed(traj)),
        ("coverage", "Coverage gaps", _coverage_section(maps)),
        ("roc", "Threat vs clutter (ROC)", _roc_section(targets, truth)),
        ("gis", "GIS exports", _gis_section(out_dir, site)),
    ]
    toc = "".join(f'<li><a href="#{sid}">{html.escape(h)}</a></li>' for sid, h, _ in sections)
    body = "\n".join(
        f'<h2 id="{sid}">{html.escape(h)}</h2>\n{content}' for sid, h, content in sections
    )
    page = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        f"<h1>{html.escape(title)}</h1>\n<ul>{toc}</ul>\n{body}\n</body>\n</html>\n"
    )
    path = out_dir / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


__all__ = ["RocCurve", "TruthMatch", "match_truth", "roc_curve", "write_report"]
