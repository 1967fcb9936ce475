"""Evaluation of the targets stage against truth, and the CWA 14747-style detection curve.

:func:`match_targets` pairs detected targets with the truth of a simulated session (one to
one, nearest first, within a horizontal halo); :func:`score_targets` turns the pairing into
the figures of a detector trial -- probability of detection with its Clopper-Pearson
interval, false alarms per square metre, pinpoint and depth errors, material-class
accuracy, the ROC of ``p_threat`` (threat versus clutter) and the recall and clutter
rejection of the dig categories. :func:`detection_curve` computes, from the physics alone,
the smallest chrome-steel ball the head detects against height, in air and over a magnetic
soil (CWA 14747-1:2003, the test of detection height against target size).

Nothing here uses the simulator; tests and benchmarks pass its truth in.

References
----------
CEN Workshop Agreement CWA 14747-1:2003, Humanitarian mine action -- Test and evaluation --
Metal detectors (chrome-steel balls as reference targets; detection in air and in soil).
Clopper, C. J. & Pearson, E. S. (1934). The use of confidence or fiducial limits illustrated
in the case of the binomial. Biometrika 26, 404-413.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq
from scipy.spatial import cKDTree

from sweepmap.conventions import MATERIAL_CLASSES, TARGET_CATEGORIES
from sweepmap.physics import objects
from sweepmap.physics.head import DoubleDHead, build_head, coil_fields_b, response
from sweepmap.physics.soil import SoilModel, SoilResponseTable, soil_signal
from sweepmap.targets.classify import clopper_pearson
from sweepmap.types import HeadConfig, Targets, TruthTarget

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "DETECTOR_NOISE_V",
    "DetectionCurve",
    "Match",
    "TargetScore",
    "detection_curve",
    "match_targets",
    "roc_curve",
    "score_targets",
    "truth_material_class",
]

#: White noise of each detector output component [V], the simulator's default
#: (``sweepmap.sim.scenario.DetectorSim.noise_v``; copied, the library does not import sim).
DETECTOR_NOISE_V = 0.01

_LIKELY_CLUTTER = TARGET_CATEGORIES[2]


@dataclass(frozen=True)
class Match:
    """One-to-one pairing of N detected targets with T truth items.

    Attributes
    ----------
    truth_of_target : (N,) int -- index of the truth item each target matched, -1 if none.
    target_of_truth : (T,) int -- index of the target each truth item matched, -1 if none.
    distance : (T,) float, m -- horizontal distance of each truth item's match (NaN: none).
    halo : float, m
    """

    truth_of_target: IntArray
    target_of_truth: IntArray
    distance: FloatArray
    halo: float

    @property
    def n_matched(self) -> int:
        """Number of matched pairs."""
        return int(np.sum(self.target_of_truth >= 0))


def match_targets(
    targets_e: ArrayLike,
    targets_n: ArrayLike,
    truth: Sequence[TruthTarget],
    *,
    halo: float = 0.05,
) -> Match:
    """Pair detections with truth items: one to one, nearest pair first, within ``halo``.

    All pairs closer than ``halo`` (horizontal distance) are taken in increasing distance;
    a pair is kept when neither member is already taken (greedy nearest-first assignment).

    Parameters
    ----------
    targets_e, targets_n : (N,) float, m -- detected easting and northing.
    truth : sequence of TruthTarget (T items).
    halo : float, m -- largest horizontal distance of a match.
    """
    te = np.atleast_1d(np.asarray(targets_e, dtype=float))
    tn = np.atleast_1d(np.asarray(targets_n, dtype=float))
    n, t = len(te), len(truth)
    truth_of_target = np.full(n, -1, dtype=np.int64)
    target_of_truth = np.full(t, -1, dtype=np.int64)
    distance = np.full(t, np.nan)
    if n and t:
        det = np.stack([te, tn], axis=1)
        ok = np.all(np.isfinite(det), axis=1)
        tru = np.array([[x.easting, x.northing] for x in truth], dtype=float)
        rows = np.flatnonzero(ok)
        pairs = cKDTree(det[ok]).sparse_distance_matrix(cKDTree(tru), halo, output_type="ndarray")
        order = np.argsort(pairs["v"], kind="stable")
        for k in order:
            i, j, d = rows[pairs["i"][k]], pairs["j"][k], pairs["v"][k]
            if truth_of_target[i] < 0 and target_of_truth[j] < 0 and d <= halo:
                truth_of_target[i] = j
                target_of_truth[j] = i
                distance[j] = d
    return Match(truth_of_target, target_of_truth, distance, float(halo))


def truth_material_class(item: TruthTarget) -> str:
    """ferrous / non-ferrous of a truth item's material (unknown for a material not known)."""
    mat = objects.MATERIALS.get(item.material)
    return mat.material_class if mat is not None else MATERIAL_CLASSES[2]


def roc_curve(score: ArrayLike, positive: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """ROC of a score (higher = more likely positive).

    Returns
    -------
    thresholds : (K,) float -- decreasing; "positive" means ``score >= threshold``. The first
        is +inf (nothing called positive).
    tpr, fpr : (K,) float -- true and false positive rates at each threshold.
    """
    s = np.asarray(score, dtype=float)
    y = np.asarray(positive, dtype=bool)
    keep = np.isfinite(s)
    s, y = s[keep], y[keep]
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    distinct = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1] if len(s) else np.zeros(0, int)
    tp = np.cumsum(y)[distinct]
    fp = np.cumsum(~y)[distinct]
    n_pos, n_neg = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    thresholds = np.r_[np.inf, s[distinct]]
    tpr = np.r_[0.0, tp / n_pos]
    fpr = np.r_[0.0, fp / n_neg]
    return thresholds, tpr, fpr


@dataclass(frozen=True)
class TargetScore:
    """Figures of a targets-stage run against truth (see :func:`score_targets`).

    Attributes
    ----------
    n_truth, n_detected, n_targets, n_false : int -- truth items, matched truth items,
        reported targets, reported targets matching no truth item.
    pd, pd_ci95 : float, (2,) float -- probability of detection and its Clopper-Pearson 95 %.
    false_alarms_per_m2 : float, 1/m^2 (NaN without an area).
    pinpoint_rmse : float, m -- horizontal RMSE of the matched targets.
    depth_rmse : float, m -- depth RMSE of the matched targets.
    material_accuracy : float -- matched targets whose material class is the truth's
        ("unknown" counts as wrong); NaN when none matched.
    n_threat, n_clutter : int -- matched threats and clutter items.
    roc_thresholds, roc_tpr, roc_fpr : (K,) float -- ROC of ``p_threat`` over the matched
        items (threat = positive).
    auc : float -- area under that ROC (NaN without both classes).
    threat_recall, threat_recall_ci95 : float, (2,) float -- matched threats NOT labelled
        likely-clutter (the safety figure).
    clutter_rejection, clutter_rejection_ci95 : float, (2,) float -- matched clutter labelled
        likely-clutter.
    halo : float, m -- of the matching.
    """

    n_truth: int
    n_detected: int
    n_targets: int
    n_false: int
    pd: float
    pd_ci95: tuple[float, float]
    false_alarms_per_m2: float
    pinpoint_rmse: float
    depth_rmse: float
    material_accuracy: float
    n_threat: int
    n_clutter: int
    roc_thresholds: FloatArray
    roc_tpr: FloatArray
    roc_fpr: FloatArray
    auc: float
    threat_recall: float
    threat_recall_ci95: tuple[float, float]
    clutter_rejection: float
    clutter_rejection_ci95: tuple[float, float]
    halo: float


def _rate(k: int, n: int) -> tuple[float, tuple[float, float]]:
    return (k / n if n else math.nan), clopper_pearson(k, n)


def score_targets(
    targets: Targets,
    truth: Sequence[TruthTarget],
    *,
    area_m2: float | None = None,
    halo: float = 0.05,
) -> TargetScore:
    """Score a dig list against truth.

    Parameters
    ----------
    targets : Targets -- the stage's output (positions, material, p_threat, category).
    truth : sequence of TruthTarget -- e.g. ``session.truth.targets`` of a simulated session.
    area_m2 : float or None, m^2 -- surveyed area, for the false-alarm rate.
    halo : float, m -- matching radius (:func:`match_targets`).

    Notes
    -----
    The ROC, recall and rejection are conditional on detection (over matched items). The
    recall counts every category but "likely-clutter" as kept: "cannot-analyse" and
    "cannot-decide" items are dug. Rows that are cannot-analyse areas (``area_m2`` finite)
    are not objects and are left out.
    """
    if targets.is_area.any():
        keep = np.flatnonzero(~targets.is_area)
        targets = type(targets)(
            **{name: getattr(targets, name)[keep] for name in targets.__dataclass_fields__}
        )
    m = match_targets(targets.position_n[:, 0], targets.position_n[:, 1], truth, halo=halo)
    t_idx = np.flatnonzero(m.target_of_truth >= 0)
    d_idx = m.target_of_truth[t_idx]
    matched = [truth[int(j)] for j in t_idx]
    n_truth, n_det = len(truth), len(t_idx)
    pd, pd_ci = _rate(n_det, n_truth)
    n_false = int(np.sum(m.truth_of_target < 0))
    fa = n_false / area_m2 if area_m2 else math.nan
    if n_det:
        dh = m.distance[t_idx]
        pin = float(np.sqrt(np.mean(dh**2)))
        depth_est = -targets.position_n[d_idx, 2]
        depth_true = np.array([x.depth_m for x in matched])
        dep = float(np.sqrt(np.nanmean((depth_est - depth_true) ** 2)))
        true_cls = np.array([truth_material_class(x) for x in matched])
        mat_acc = float(np.mean(targets.material[d_idx] == true_cls))
    else:
        pin = dep = mat_acc = math.nan
    is_threat: NDArray[np.bool_] = np.array([x.threat for x in matched], dtype=np.bool_)
    is_clutter = np.logical_not(is_threat)
    p = targets.p_threat[d_idx]
    n_thr, n_clu = int(is_threat.sum()), int(is_clutter.sum())
    if n_thr and n_clu:
        thr, tpr, fpr = roc_curve(p, is_threat)
        auc = float(np.trapezoid(np.r_[tpr, 1.0], np.r_[fpr, 1.0]))
    else:
        thr, tpr, fpr, auc = np.zeros(0), np.zeros(0), np.zeros(0), math.nan
    clutter_label = np.asarray(targets.category[d_idx] == _LIKELY_CLUTTER, dtype=np.bool_)
    rec, rec_ci = _rate(int(np.sum(is_threat & np.logical_not(clutter_label))), n_thr)
    rej, rej_ci = _rate(int(np.sum(is_clutter & clutter_label)), n_clu)
    return TargetScore(
        n_truth,
        n_det,
        len(targets),
        n_false,
        pd,
        pd_ci,
        fa,
        pin,
        dep,
        mat_acc,
        n_thr,
        n_clu,
        thr,
        tpr,
        fpr,
        auc,
        rec,
        rec_ci,
        rej,
        rej_ci,
        float(halo),
    )


# --- detection curve -----------------------------------------------------------------------


@dataclass(frozen=True)
class DetectionCurve:
    """Minimum detectable ball diameter against height (:func:`detection_curve`).

    Attributes
    ----------
    height_m : (H,) float, m -- coil plane to the top of the ball.
    diameter_air_m, diameter_soil_m : (H,) float, m -- smallest detectable ball (NaN: none
        up to ``max_diameter_m``).
    threshold_air_v, threshold_soil_v : (H,) float, V -- detection threshold on |signal|.
    soil_sd_v : (H,) float, V -- soil signal variability along its dominant phase.
    material : str
    k_sigma : float
    """

    height_m: FloatArray
    diameter_air_m: FloatArray
    diameter_soil_m: FloatArray
    threshold_air_v: FloatArray
    threshold_soil_v: FloatArray
    soil_sd_v: FloatArray
    material: str
    k_sigma: float


def _most_sensitive_point(
    grid: tuple[FloatArray, FloatArray], head: DoubleDHead, depth: float
) -> FloatArray:
    """(1, 3) body point of largest |h_R . h_T| on the plane ``depth`` below the coil centre."""
    xx, yy = grid
    pts = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, -depth)], axis=1)
    h_t, h_r = coil_fields_b(head, pts)
    return pts[[int(np.argmax(np.abs(np.einsum("ni,ni->n", h_t, h_r))))]]


def detection_curve(
    heights_m: ArrayLike | None = None,
    *,
    head_config: HeadConfig | None = None,
    noise_v: float = DETECTOR_NOISE_V,
    k_sigma: float = 5.0,
    soil: SoilModel | None = None,
    height_jitter_m: float = 0.01,
    material: str = "chrome-steel",
    max_diameter_m: float = 0.2,
    n_soil: int = 4000,
    seed: int = 0,
) -> DetectionCurve:
    """Smallest ball of ``material`` detected against height, in air and over soil.

    The ball's top is at the ground surface, ``height`` below the coil plane, on the head's
    axis of greatest sensitivity (the point of that plane where the TX-RX coupling
    ``|h_R . h_T|`` peaks, searched on a 5 mm grid). Its signal is the head's forward model
    (:func:`sweepmap.physics.head.response`) of the sphere's moment tensor
    (:func:`sweepmap.physics.objects.sphere`), ``gain omega mu0 I_T |M(d)| |h_R . h_T|``;
    it is detected when it reaches
    ``k_sigma * sigma``. In air ``sigma = noise_v``; over soil
    ``sigma = sqrt(noise_v^2 + s^2)`` with ``s`` the standard deviation of the soil signal
    (:func:`sweepmap.physics.soil.soil_signal`, after removing its mean as a ground balance
    would) along its dominant phase, over ``n_soil`` random positions of a 20 m square with
    the head height jittered by ``height_jitter_m`` (operator). The smallest diameter is
    found by Brent's method.

    Parameters
    ----------
    heights_m : (H,) float, m -- default 50-300 mm in 25 mm steps.
    head_config : HeadConfig or None -- default ATMID head.
    noise_v : float, V -- detector white noise per component (the simulator's 0.01 V).
    k_sigma : float -- threshold in standard deviations.
    soil : SoilModel or None -- default :class:`SoilModel` (a moderately magnetic soil).
    height_jitter_m : float, m
    material : str -- a key of :data:`sweepmap.physics.objects.MATERIALS`.
    max_diameter_m : float, m -- largest ball searched.
    n_soil : int
    seed : int -- of the soil's random fields and positions.
    """
    hs = (
        np.arange(0.05, 0.3001, 0.025)
        if heights_m is None
        else np.atleast_1d(np.asarray(heights_m, dtype=float))
    )
    head = build_head(head_config or HeadConfig())
    cfg = head.config
    g = np.arange(-0.2, 0.2001, 0.005)
    grid = np.meshgrid(g, g)
    freq = cfg.frequency_hz
    soil_model = soil if soil is not None else SoilModel(seed=seed)
    table = SoilResponseTable.for_head(head)
    rng = np.random.default_rng(seed)
    e = rng.uniform(-10.0, 10.0, n_soil)
    n = rng.uniform(-10.0, 10.0, n_soil)
    jitter = rng.normal(0.0, height_jitter_m, n_soil)

    def amplitude(d: float, h: float) -> float:
        moment = objects.sphere(d, material).moment_tensor(freq)
        point = _most_sensitive_point(grid, head, h + d / 2.0)
        return float(np.abs(response(head, point, moment))[0])

    d_air: list[float] = []
    d_soil: list[float] = []
    t_air: list[float] = []
    t_soil: list[float] = []
    s_sd: list[float] = []
    for h in hs:
        s = soil_signal(table, soil_model, e, n, np.maximum(h + jitter, 1e-3), 0.0, 0.0)
        z = np.stack([s.real, s.imag])
        s_dom = float(math.sqrt(max(np.linalg.eigvalsh(np.cov(z))[-1], 0.0)))
        s_sd.append(s_dom)
        for thr, out, store in (
            (k_sigma * noise_v, d_air, t_air),
            (k_sigma * math.hypot(noise_v, s_dom), d_soil, t_soil),
        ):
            store.append(thr)

            def f(logd: float, thr: float = thr, h: float = float(h)) -> float:
                return math.log(amplitude(math.exp(logd), h) / thr)

            lo, hi = math.log(1e-4), math.log(max_diameter_m)
            if f(hi) < 0:
                out.append(math.nan)
            elif f(lo) > 0:
                out.append(1e-4)
            else:
                out.append(math.exp(brentq(f, lo, hi, xtol=1e-6)))
    return DetectionCurve(
        hs,
        np.array(d_air),
        np.array(d_soil),
        np.array(t_air),
        np.array(t_soil),
        np.array(s_sd),
        material,
        float(k_sigma),
    )
