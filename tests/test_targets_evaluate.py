"""Evaluation against truth, the detection curve and targets.csv (sweepmap.targets.evaluate /
output)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from sweepmap.conventions import TARGET_COLUMNS
from sweepmap.physics import objects
from sweepmap.physics.head import build_head, response
from sweepmap.physics.soil import SoilModel
from sweepmap.targets.evaluate import (
    DETECTOR_NOISE_V,
    DetectionCurve,
    detection_curve,
    match_targets,
    roc_curve,
    score_targets,
)
from sweepmap.targets.output import (
    EXTRA_COLUMNS,
    plot_roc,
    rank_targets,
    read_targets,
    write_targets,
)
from sweepmap.types import HeadConfig, Targets, TruthTarget


def _truth(
    e: float, n: float, depth: float = 0.05, threat: bool = False, mat: str = "steel"
) -> TruthTarget:
    return TruthTarget(f"T{e:.2f}_{n:.2f}", "sphere", mat, 0.01, e, n, depth, threat)


def _targets(
    pos: np.ndarray,
    p: np.ndarray,
    category: list[str],
    material: list[str] | None = None,
    snr: np.ndarray | None = None,
) -> Targets:
    n = len(pos)
    principal = np.full((n, 3), np.nan + 0j)
    if n:
        principal[0] = [3e-6 - 1e-7j, 1e-6, 1e-6 + 2e-8j]
    return Targets(
        target_id=np.array([f"D{i + 1}" for i in range(n)]),
        position_n=np.asarray(pos, float),
        position_sd_n=np.full((n, 3), 0.005),
        polarizability=np.linspace(1e-7, 1e-6, n) * np.exp(-0.2j),
        polarizability_sd=np.full(n, 1e-8),
        principal=principal,
        snr=np.linspace(20, 80, n) if snr is None else snr,
        material=np.array(material or ["ferrous"] * n),
        diameter=np.full(n, 0.01),
        p_threat=np.asarray(p, float),
        category=np.array(category),
        label=np.array(["fragment-steel"] * n),
        fit_rmse=np.full(n, 0.003),
        area_m2=np.full(n, np.nan),
    )


# --- matching ------------------------------------------------------------------------------


def test_match_is_one_to_one_nearest_first_within_the_halo() -> None:
    truth = [_truth(0.0, 0.0), _truth(0.5, 0.0), _truth(1.0, 1.0)]
    # two detections near truth 0 (the nearer wins), one near truth 1, one far from all
    m = match_targets([0.03, 0.01, 0.52, 3.0], [0.0, 0.0, 0.01, 3.0], truth, halo=0.05)
    assert m.truth_of_target.tolist() == [-1, 0, 1, -1]
    assert m.target_of_truth.tolist() == [1, 2, -1]
    assert m.distance[0] == pytest.approx(0.01)
    assert m.distance[1] == pytest.approx(math.hypot(0.02, 0.01))
    assert np.isnan(m.distance[2]) and m.n_matched == 2
    # a detection just outside the halo does not match
    assert match_targets([0.0501], [0.0], truth[:1], halo=0.05).n_matched == 0
    # GIVEN one detection between two truth items THEN it takes the nearer one only
    m2 = match_targets([0.24], [0.0], [_truth(0.0, 0.0), _truth(0.5, 0.0)], halo=0.3)
    assert m2.target_of_truth.tolist() == [0, -1]


def test_roc_matches_a_brute_force_count() -> None:
    rng = np.random.default_rng(0)
    y = rng.uniform(size=300) < 0.3
    s = rng.normal(size=300) + 1.5 * y
    thr, tpr, fpr = roc_curve(s, y)
    assert thr[0] == np.inf and tpr[0] == 0 and fpr[0] == 0
    for k in (5, 50, 150, len(thr) - 1):
        assert tpr[k] == pytest.approx(np.mean(s[y] >= thr[k]))
        assert fpr[k] == pytest.approx(np.mean(s[~y] >= thr[k]))
    assert tpr[-1] == 1.0 and fpr[-1] == 1.0


def test_score_figures_are_the_known_ones() -> None:
    """GIVEN 40 truth items (10 threats), 36 detected with known offsets, 4 false alarms
    THEN pd, its interval, the false-alarm rate, RMSEs, AUC and the category rates."""
    rng = np.random.default_rng(1)
    e = rng.uniform(0, 4, 40)
    n = np.arange(40) * 0.25
    threat = np.arange(40) < 10
    truth = [
        TruthTarget(
            f"T{i}",
            "sphere",
            "aluminium" if i % 2 else "steel",
            0.01,
            e[i],
            n[i],
            0.05,
            bool(threat[i]),
        )
        for i in range(40)
    ]
    det = np.arange(36)
    off = 0.02 * np.stack([np.cos(det), np.sin(det)], axis=1)  # 20 mm exactly
    depth_err = np.where(det % 2, 0.01, -0.01)
    pos = np.stack([e[det] + off[:, 0], n[det] + off[:, 1], -(0.05 + depth_err)], axis=1)
    pos = np.vstack([pos, [[10.0, 10.0, -0.05]] * 4])
    p = np.r_[np.where(threat[det], 0.9, 0.1), [0.5] * 4]
    p[12] = 0.95  # one clutter item above a threat: the AUC is not 1
    cat = np.where(p >= 0.5, "dig", "likely-clutter").tolist()
    cat[3] = "likely-clutter"  # a threat released: recall 9/10
    mats = ["non-ferrous" if i % 2 else "ferrous" for i in det] + ["unknown"] * 4
    mats[5] = "unknown"
    s = score_targets(_targets(pos, p, cat, mats), truth, area_m2=16.0, halo=0.05)
    assert (s.n_truth, s.n_detected, s.n_false, s.n_targets) == (40, 36, 4, 40)
    assert s.pd == pytest.approx(0.9)
    assert s.pd_ci95[0] < 0.9 < s.pd_ci95[1]
    assert s.pd_ci95 == pytest.approx((0.7634, 0.9721), abs=1e-3)  # Clopper-Pearson 36/40
    assert s.false_alarms_per_m2 == pytest.approx(0.25)
    assert s.pinpoint_rmse == pytest.approx(0.02)
    assert s.depth_rmse == pytest.approx(0.01)
    assert s.material_accuracy == pytest.approx(35 / 36)
    assert (s.n_threat, s.n_clutter) == (10, 26)
    # AUC by pair counting: 1 clutter item outranks 10 threats of 260 pairs (its 0.95 is above
    # the threats' 0.9)
    assert s.auc == pytest.approx(1 - 10 / 260)
    assert s.threat_recall == pytest.approx(0.9)
    assert s.clutter_rejection == pytest.approx(25 / 26)


def test_score_on_a_simulated_session() -> None:
    """GIVEN a simulated area scan's truth and detections scattered by 1 cm (sd) about it,
    THEN all are matched and the pinpoint RMSE is the scatter's (within its sampling error)."""
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    session = simulate(load_scenario("area-scan", seed=3, duration_s=20.0))
    assert session.truth is not None
    truth = list(session.truth.targets)
    rng = np.random.default_rng(4)
    k = len(truth)
    pos = np.array([[t.easting, t.northing, -t.depth_m] for t in truth])
    pos[:, :2] += rng.normal(0, 0.01, (k, 2))
    p = np.array([0.9 if t.threat else 0.05 for t in truth])
    cat = ["dig" if t.threat else "likely-clutter" for t in truth]
    s = score_targets(_targets(pos, p, cat), truth, area_m2=1.0, halo=0.05)
    assert s.n_detected == k and s.n_false == 0 and s.pd == 1.0
    assert s.pinpoint_rmse < 0.03
    assert s.threat_recall == 1.0 and s.clutter_rejection == 1.0 and s.auc == 1.0


# --- detection curve -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def curve() -> DetectionCurve:
    return detection_curve(np.array([0.05, 0.1, 0.15, 0.2, 0.25]), n_soil=1500)


def test_detection_curve_grows_with_height_and_soil_makes_it_worse(curve: DetectionCurve) -> None:
    d_air, d_soil = curve.diameter_air_m, curve.diameter_soil_m
    assert np.all(np.isfinite(d_air)) and np.all(np.isfinite(d_soil))
    assert np.all(np.diff(d_air) > 0)
    assert np.all(np.diff(d_soil) > 0)
    assert np.all(d_soil > d_air)
    assert np.all(curve.threshold_soil_v > curve.threshold_air_v)
    assert np.all(curve.threshold_air_v == pytest.approx(5.0 * DETECTOR_NOISE_V))


def test_detection_curve_is_at_the_threshold(curve: DetectionCurve) -> None:
    """The minimum ball's signal, recomputed on the head's axis of greatest sensitivity, is
    the threshold; a slightly smaller ball anywhere on that plane stays below it."""
    head = build_head(HeadConfig())
    g = np.arange(-0.2, 0.2001, 0.005)
    xx, yy = np.meshgrid(g, g)
    h, d = curve.height_m[1], curve.diameter_air_m[1]
    pts = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, -(h + d / 2))], axis=1)
    amp = np.abs(response(head, pts, objects.sphere(d, "chrome-steel").moment_tensor(8170.0)))
    assert amp.max() == pytest.approx(curve.threshold_air_v[1], rel=1e-4)
    d2 = 0.98 * d
    pts[:, 2] = -(h + d2 / 2)
    amp2 = np.abs(response(head, pts, objects.sphere(d2, "chrome-steel").moment_tensor(8170.0)))
    assert amp2.max() < curve.threshold_air_v[1]


def test_a_quieter_soil_is_closer_to_air(curve: DetectionCurve) -> None:
    """GIVEN the pinpoint preset's weak soil instead of the default moderately magnetic one."""
    quiet = detection_curve(
        np.array([0.1]), soil=SoilModel(chi_dc=5e-5, delta_chi=1e-5), n_soil=800
    )
    assert curve.height_m[1] == pytest.approx(0.1)
    assert quiet.diameter_air_m[0] == pytest.approx(curve.diameter_air_m[1])
    assert quiet.diameter_air_m[0] < quiet.diameter_soil_m[0] < curve.diameter_soil_m[1]
    assert quiet.soil_sd_v[0] < curve.soil_sd_v[1]


# --- output --------------------------------------------------------------------------------


def test_rank_order() -> None:
    cats = ["likely-clutter", "cannot-decide", "dig", "cannot-analyse", "dig", "cannot-analyse"]
    p = np.array([0.001, 0.3, 0.6, np.nan, 0.99, 0.2])
    snr = np.array([50.0, 50.0, 50.0, 8.0, 50.0, 30.0])
    t = _targets(np.zeros((6, 3)), p, cats, snr=snr)
    r = rank_targets(t)
    # dig by p, then cannot-analyse (strongest first), cannot-decide, likely-clutter last
    assert r.target_id.tolist() == ["D5", "D3", "D6", "D4", "D2", "D1"]
    assert r.category.tolist()[:4] == ["dig", "dig", "cannot-analyse", "cannot-analyse"]


def test_targets_csv_columns_and_round_trip(tmp_path: Path) -> None:
    pos = np.array([[0.1, 0.2, -0.05], [0.3, -0.1, -0.12], [0.0, 0.0, -0.02]])
    t = rank_targets(
        _targets(pos, np.array([0.9, 0.01, 0.4]), ["dig", "likely-clutter", "cannot-decide"])
    )
    path = write_targets(t, tmp_path / "targets.csv")
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert tuple(header[: len(TARGET_COLUMNS)]) == TARGET_COLUMNS
    assert tuple(header[len(TARGET_COLUMNS) :]) == EXTRA_COLUMNS
    assert header[len(TARGET_COLUMNS) : len(TARGET_COLUMNS) + 5] == [
        "snr",
        "polarizability_re",
        "polarizability_im",
        "label",
        "fit_rmse",
    ]
    assert [r[1] for r in rows[1:]] == ["1", "2", "3"]
    # depth is positive down, SI
    assert float(rows[1][header.index("depth")]) == pytest.approx(0.05)
    back = read_targets(path)
    for name in t.__dataclass_fields__:
        a, b = getattr(t, name), getattr(back, name)
        if a.dtype.kind in "fc":
            np.testing.assert_array_equal(a, b)  # exact, NaN included
        else:
            assert a.tolist() == b.tolist()


def test_read_targets_names_a_missing_column(tmp_path: Path) -> None:
    f = tmp_path / "t.csv"
    f.write_text(",".join(c for c in TARGET_COLUMNS if c != "p_threat") + "\n")
    with pytest.raises(ValueError, match="p_threat"):
        read_targets(f)


def test_plot_roc_writes_a_png(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    truth = [_truth(float(i), 0.0, threat=i < 3) for i in range(8)]
    pos = np.array([[t.easting, t.northing, -0.05] for t in truth])
    p = np.array([0.9, 0.8, 0.3, 0.4, 0.1, 0.05, 0.01, 0.2])
    cat = ["dig", "dig", "cannot-decide", "cannot-decide"] + ["likely-clutter"] * 4
    s = score_targets(_targets(pos, p, cat), truth)
    out = plot_roc(s, tmp_path / "roc.png")
    img = mpimg.imread(out)
    assert img.shape[0] > 300 and img.shape[1] > 300
    assert s.auc == pytest.approx(14 / 15)  # one clutter (0.4) above one threat (0.3)
