"""Issue 6 figures: targets of the pinpoint preset, a clutter field, a head that differs from
the nominal model, and the cost of gridding plus inversion.

Every session is simulated here; the processing is the pipeline's own
(:func:`sweepmap.pipeline.image_session`, :func:`sweepmap.pipeline.head_model` and
:func:`sweepmap.targets.characterise_targets`). Two sources of the head's trajectory:

* ``"truth"``: the simulator's coil-centre truth (isolates imaging and targets from the
  navigation: what the stage can do with a perfect position);
* ``"navigation"``: the pipeline's two-pass markers and navigation with the real marker fixes
  (what a user gets today).
"""

from __future__ import annotations

import math
import multiprocessing as mp
from dataclasses import replace
from typing import Any

import numpy as np

from sweepmap.pipeline import image_session, markers_and_navigation
from sweepmap.sim.scenario import RandomTargets, Scenario, TargetSpec, load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.sim.truth import truth_navigation
from sweepmap.targets import ThreatClassifier, characterise_targets, match_targets
from sweepmap.targets.run import default_classifier
from sweepmap.types import HeadConfig, NavTrajectory, Session

#: the thesis' spheres (section 5.1.2): materials and diameters
SPHERE_MATERIALS = ("chrome-steel", "inox-420", "brass", "bronze", "aluminium")
SPHERE_DIAMETERS = (0.010, 0.020, 0.025)
FERROUS = {"chrome-steel", "inox-420", "steel"}


def truth_trajectory(session: Session, scenario: Scenario | None = None) -> NavTrajectory:
    """The simulator's coil-centre truth (:func:`sweepmap.sim.truth.truth_navigation`)."""
    return truth_navigation(session, scenario)


def sphere_scenario(
    seed: int, *, duration_s: float = 60.0, head: HeadConfig | None = None, n_spheres: int = 1
) -> Scenario:
    """The pinpoint preset (markers, soil, reference passes) with its targets replaced by
    ``n_spheres`` of the thesis' spheres at random depths (1-8 cm) along the sweep line
    between the markers (|easting| <= 0.22 m, clear of their footprints), 15 cm or more
    apart."""
    sc = load_scenario("pinpoint", seed=seed, duration_s=duration_s)
    rng = np.random.default_rng(10_000 + seed)
    eastings: list[float] = []
    while len(eastings) < n_spheres:
        e = float(rng.uniform(-0.22, 0.22))
        if all(abs(e - x) >= 0.15 for x in eastings):
            eastings.append(e)
    specs = tuple(
        TargetSpec(
            f"S{k + 1}",
            "sphere",
            str(rng.choice(SPHERE_MATERIALS)),
            float(rng.choice(SPHERE_DIAMETERS)),
            e,
            float(rng.uniform(-0.02, 0.02)),
            float(rng.uniform(0.01, 0.08)),
            False,
        )
        for k, e in enumerate(eastings)
    )
    sc = replace(sc, targets=specs, random_targets=RandomTargets())
    if head is not None:
        sc = replace(sc, head=head)
    return sc


def _trajectory(session: Session, source: str, scenario: Scenario) -> NavTrajectory:
    if source == "truth":
        return truth_trajectory(session, scenario)
    from navigation_bench import device_calibration  # benchmarks/ on sys.path

    _, _, nav = markers_and_navigation(session, device_calibration())
    return nav.best


def _classifier(head: HeadConfig) -> ThreatClassifier:
    return default_classifier(head)


def sphere_rows(session: Session, analysis: Any) -> list[dict[str, float]]:
    """One row per truth sphere matched within 5 cm: errors and class."""
    assert session.truth is not None
    t = analysis.targets
    truth = session.truth.targets
    m = match_targets(t.position_n[:, 0], t.position_n[:, 1], truth, halo=0.05)
    rows = []
    for j, item in enumerate(truth):
        k = int(m.target_of_truth[j])
        if k < 0:
            rows.append({"matched": 0.0, "snr": math.nan})
            continue
        cls = "ferrous" if item.material in FERROUS else "non-ferrous"
        rows.append(
            {
                "item": f"{item.material} {item.diameter_m * 1e3:.0f} mm at {item.depth_m * 1e2:.1f} cm",
                "matched": 1.0,
                "snr": float(t.snr[k]),
                "horizontal_m": float(
                    np.hypot(t.position_n[k, 0] - item.easting, t.position_n[k, 1] - item.northing)
                ),
                "depth_err_m": float(-t.position_n[k, 2] - item.depth_m),
                "depth_m": item.depth_m,
                "class_right": float(t.material[k] == cls),
                "diameter_rel": float(t.diameter[k] / item.diameter_m - 1.0),
                "z_e": float((t.position_n[k, 0] - item.easting) / t.position_sd_n[k, 0]),
                "z_n": float((t.position_n[k, 1] - item.northing) / t.position_sd_n[k, 1]),
                "z_d": float((-t.position_n[k, 2] - item.depth_m) / t.position_sd_n[k, 2]),
            }
        )
    return rows


def _one_sphere_seed(args: tuple[int, str, str]) -> dict[str, Any]:
    seed, source, variant = args
    head_true = None
    if variant == "head260":
        head_true = replace(
            HeadConfig(), diameter_m=0.26, gain=HeadConfig().gain * 1.2, phase=math.radians(5)
        )
    scenario = sphere_scenario(seed, head=head_true)
    session = simulate(scenario)
    if head_true is not None:  # the session claims the nominal head
        session = replace(session, config=replace(session.config, head=HeadConfig()))
        session = replace(
            session,
            references={
                k: replace(r, config=replace(r.config, head=HeadConfig()))
                for k, r in session.references.items()
            },
        )
    traj = _trajectory(session, source, scenario)
    out: dict[str, Any] = {"seed": seed}
    heads: dict[str, Any] = {"calibrated": None}  # head_model, as the pipeline does
    if variant == "head260":
        from sweepmap.physics.head import build_head

        heads["nominal"] = build_head(HeadConfig())
    for name, given in heads.items():
        im = image_session(session, traj, given)
        analysis = characterise_targets(
            im.balanced,
            im.maps,
            im.head,
            markers=session.markers,
            classifier=_classifier(im.head.config),
            soil_shape=im.balance.height_law(im.balanced),
        )
        out[name + "_head"] = {k: v for k, v in im.head_info.items() if k != "source"}
        out[name] = sphere_rows(session, analysis)
        out[name + "_n_targets"] = len(analysis.targets)
    return out


def _summarise_spheres(rows: list[dict[str, float]]) -> dict[str, float]:
    good = [r for r in rows if r["matched"] and r["snr"] >= 10]
    n_all = len(rows)
    if not good:
        return {"n": 0, "n_truth": n_all}
    h = np.array([r["horizontal_m"] for r in good])
    d = np.array([r["depth_err_m"] for r in good])
    rel = np.array([abs(r["diameter_rel"]) for r in good])
    z = np.array([[r["z_e"], r["z_n"], r["z_d"]] for r in good])
    return {
        "n_truth": n_all,
        "n_matched": int(sum(r["matched"] for r in rows)),
        "n": len(good),
        "position_rmse_m": float(np.sqrt(np.mean(h**2))),
        "position_p95_m": float(np.percentile(h, 95)),
        "depth_rmse_m": float(np.sqrt(np.mean(d**2))),
        "depth_rel_rmse": float(
            np.sqrt(np.mean((d / np.array([r["depth_m"] for r in good])) ** 2))
        ),
        "material_right": float(np.mean([r["class_right"] for r in good])),
        "diameter_within_20pct": float(np.mean(rel <= 0.2)),
        "diameter_rel_median": float(np.median(rel)),
        "z_rms_east_north_depth": [float(v) for v in np.sqrt(np.nanmean(z**2, axis=0))],
    }


def bench_spheres(
    seeds: list[int], source: str = "truth", variant: str = "nominal", processes: int = 2
) -> dict[str, Any]:
    """Acceptance 1 (and 4 with ``variant="head260"``) over ``seeds``."""
    with mp.get_context("spawn").Pool(processes) as pool:
        runs = pool.map(_one_sphere_seed, [(s, source, variant) for s in seeds])
    out: dict[str, Any] = {"seeds": seeds, "source": source, "variant": variant}
    for name in ("calibrated", "nominal"):
        rows = [r for run in runs for r in run.get(name, [])]
        if rows:
            out[name] = _summarise_spheres(rows)
            out[name + "_rows"] = rows
    return out


# --- clutter field ---------------------------------------------------------------------------


def clutter_items(n_items: int, threat_every: int, seed: int) -> list[TargetSpec]:
    """The field's items: every ``threat_every``-th a low-metal mine, the rest the simulator's
    clutter mix (sim/targets.py CLUTTER), depths 1-10 cm, random tilts."""
    from sweepmap.sim.targets import random_targets

    rng = np.random.default_rng(seed)
    clutter = random_targets(
        RandomTargets(count=4 * n_items, region_m=(0, 0, 0, 0), threat_fraction=0.0), rng
    )
    mines = random_targets(
        RandomTargets(count=n_items, region_m=(0, 0, 0, 0), threat_fraction=1.0), rng
    )
    items = []
    for k in range(n_items):
        spec = mines[k] if k % threat_every == 0 else clutter[k]
        items.append(replace(spec, id=f"C{k + 1}", easting=0.0, northing=0.0))
    return items


def _one_item(args: tuple[int, TargetSpec, int]) -> dict[str, Any]:
    k, spec, seed = args
    sc = load_scenario("pinpoint", seed=seed, duration_s=25.0)
    sc = replace(sc, targets=(spec,), random_targets=RandomTargets(), reference_passes=())
    session = simulate(sc)
    traj = truth_trajectory(session, sc)
    im = image_session(session, traj)
    analysis = characterise_targets(
        im.balanced,
        im.maps,
        im.head,
        markers=session.markers,
        soil_shape=im.balance.height_law(im.balanced),
        release_clutter=True,  # the figure of the classifier (the product holds releases)
    )  # the default classifier, fitted once per worker
    t = analysis.targets
    assert session.truth is not None
    m = match_targets(t.position_n[:, 0], t.position_n[:, 1], session.truth.targets, halo=0.05)
    j = int(m.target_of_truth[0])
    row: dict[str, Any] = {
        "k": k,
        "kind": spec.kind,
        "material": spec.material,
        "threat": bool(spec.threat),
        "depth_m": spec.depth_m,
        "detected": j >= 0,
        "n_targets": len(t),
    }
    if j >= 0:
        row.update(
            p_threat=float(t.p_threat[j]),
            category=str(t.category[j]),
            snr=float(t.snr[j]),
            label=str(t.label[j]),
        )
    return row


def bench_clutter(
    n_items: int = 220,
    threat_every: int = 10,
    processes: int = 2,
    seed: int = 6,
    session_seed0: int = 500,
) -> dict[str, Any]:
    """Acceptance 2: a standard clutter field of ``n_items`` (every ``threat_every``-th a
    mine), each under its own pinpoint session with the preset's soil and markers, positions
    from truth."""
    items = clutter_items(n_items, threat_every, seed=seed)
    with mp.get_context("spawn").Pool(processes) as pool:
        rows = pool.map(_one_item, [(k, s, session_seed0 + k) for k, s in enumerate(items)])
    from sweepmap.targets.classify import clopper_pearson
    from sweepmap.targets.evaluate import roc_curve

    det = [r for r in rows if r["detected"]]
    threats = [r for r in det if r["threat"]]
    clutter = [r for r in det if not r["threat"]]
    kept = sum(r["category"] != "likely-clutter" for r in threats)
    rejected = sum(r["category"] == "likely-clutter" for r in clutter)
    score = np.array([r["p_threat"] for r in det], float)
    positive = np.array([r["threat"] for r in det], bool)
    finite = np.isfinite(score)
    _, tpr, fpr = roc_curve(np.where(finite, score, 1.0), positive)
    auc = float(np.trapezoid(tpr, fpr))
    # the threshold that keeps every detected threat: the lowest threat p_threat
    p_min = min((r["p_threat"] for r in threats if np.isfinite(r["p_threat"])), default=math.nan)
    below = sum(np.isfinite(r["p_threat"]) and r["p_threat"] < p_min for r in clutter)
    by_kind: dict[str, list[int]] = {}
    for r in clutter:
        c = by_kind.setdefault(f"{r['kind']}/{r['material']}", [0, 0])
        c[0] += 1
        c[1] += r["category"] == "likely-clutter"
    cats: dict[str, int] = {}
    for r in det:
        cats[r["category"]] = cats.get(r["category"], 0) + 1
    return {
        "n_items": n_items,
        "n_threats": sum(s.threat for s in items),
        "n_detected": len(det),
        "pd": len(det) / n_items,
        "pd_ci95": clopper_pearson(len(det), n_items),
        "threat_recall": kept / max(len(threats), 1),
        "threat_recall_ci95": clopper_pearson(kept, len(threats)),
        "clutter_likely_clutter": rejected / max(len(clutter), 1),
        "clutter_likely_clutter_ci95": clopper_pearson(rejected, len(clutter)),
        "clutter_below_lowest_threat": below / max(len(clutter), 1),
        "auc": auc,
        "categories": cats,
        "by_kind": {k: v[1] / v[0] for k, v in sorted(by_kind.items())},
        "missed": [
            (r["kind"], r["material"], round(r["depth_m"], 3)) for r in rows if not r["detected"]
        ],
        "classifier": default_classifier(HeadConfig()).summary(),
    }


# --- speed ---------------------------------------------------------------------------------

SPEED_CODE = """
import json, os, sys, time
os.sched_setaffinity(0, {{0}})
sys.path.insert(0, "benchmarks")
from dataclasses import replace
import numpy as np
from targets_bench import truth_trajectory, _classifier
from sweepmap.imaging import georeference, GroundBalance, grid_samples
from sweepmap.pipeline import head_model
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.targets import characterise_targets
sc = load_scenario("pinpoint", seed={seed}, duration_s=600.0, count_targets=17)
session = simulate(sc)
traj = truth_trajectory(session, sc)
t0 = time.perf_counter(); samples = georeference(session.detector, traj, full_scale_v="auto")
t1 = time.perf_counter()
head = head_model(session, samples.time_offset)[0]  # reference-pass calibration: not timed
clf = _classifier(head.config)  # fitted once per process: not timed
t2 = time.perf_counter(); bal = GroundBalance().fit(samples, head); s2 = bal.transform(samples)
t3 = time.perf_counter(); maps = grid_samples(s2)
t4 = time.perf_counter(); a = characterise_targets(s2, maps, head, markers=session.markers, classifier=clf, soil_shape=bal.height_law(s2))
t5 = time.perf_counter()
print(json.dumps({{"georef_s": t1 - t0, "ground_s": t3 - t2, "grid_s": t4 - t3, "targets_s": t5 - t4,
                  "n_targets": len(a.targets), "n_samples": len(samples.time)}}))
"""


def bench_speed(child: Any, repeats: int = 3) -> dict[str, Any]:
    """Acceptance 5: one core, a 10-minute pinpoint session (20 targets), median of
    ``repeats`` (fresh interpreters; numba compile warmed by the first)."""
    runs = [child(SPEED_CODE.format(seed=s)) for s in range(1, repeats + 1)]
    out: dict[str, Any] = {"runs": runs}
    for key in ("georef_s", "ground_s", "grid_s", "targets_s"):
        out[key] = float(np.median([r[key] for r in runs]))
    out["grid_plus_inversion_s"] = float(np.median([r["grid_s"] + r["targets_s"] for r in runs]))
    out["n_targets"] = [r["n_targets"] for r in runs]
    return out


def _mm(x: float) -> str:
    return f"{x * 1e3:.1f} mm"


def _sphere_cells(r: dict[str, Any]) -> str:
    if not r.get("n"):
        return "no sphere with SNR >= 10 matched"
    z = r["z_rms_east_north_depth"]
    return (
        f"position RMSE **{_mm(r['position_rmse_m'])}** (p95 {_mm(r['position_p95_m'])}), "
        f"depth RMSE **{_mm(r['depth_rmse_m'])}** ({r['depth_rel_rmse'] * 100:.0f} % RMS), "
        f"material right {r['material_right'] * 100:.0f} %, diameter within 20 % "
        f"{r['diameter_within_20pct'] * 100:.0f} % (median error "
        f"{r['diameter_rel_median'] * 100:.1f} %); error/sd RMS e/n/depth "
        f"{z[0]:.1f}/{z[1]:.1f}/{z[2]:.1f}; {r['n']} of {r['n_truth']} spheres"
    )


def targets_figures(seeds: int = 30, nav_seeds: int = 10, clutter_items: int = 220) -> dict:
    """Every issue-6 figure (see the module docstring)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from run import _child  # benchmarks/run.py

    out: dict[str, Any] = {}
    print("targets: spheres, truth trajectory ...", flush=True)
    out["truth"] = bench_spheres(list(range(1, seeds + 1)), "truth")
    print("targets: spheres, navigated ...", flush=True)
    out["navigation"] = bench_spheres(list(range(1, nav_seeds + 1)), "navigation")
    print("targets: head differs from the nominal model ...", flush=True)
    out["head260"] = bench_spheres(list(range(1, max(4, seeds // 3) + 1)), "truth", "head260")
    print(f"targets: clutter field of {clutter_items} items ...", flush=True)
    out["clutter"] = bench_clutter(clutter_items)
    print("targets: a mine-rich field (every third item a mine) ...", flush=True)
    out["clutter_mines"] = bench_clutter(60, 3, seed=77, session_seed0=700)
    print("targets: speed ...", flush=True)
    out["speed"] = bench_speed(_child)
    out["cwa"] = cwa_curve()
    return out


def cwa_curve() -> dict[str, Any]:
    """CWA 14747-style minimum detectable chrome-steel ball against height, in air, over the
    pinpoint preset's soil and over the default (moderately magnetic) soil model."""
    from sweepmap.physics.soil import SoilModel
    from sweepmap.targets import detection_curve

    heights = np.array([0.05, 0.10, 0.15, 0.20, 0.30])
    preset = load_scenario("pinpoint").soil
    strong = detection_curve(heights, soil=SoilModel())
    weak = detection_curve(heights, soil=preset)
    return {
        "height_m": heights.tolist(),
        "air_m": strong.diameter_air_m.tolist(),
        "soil_preset_m": weak.diameter_soil_m.tolist(),
        "soil_default_m": strong.diameter_soil_m.tolist(),
        "k_sigma": strong.k_sigma,
        "chi_preset": preset.chi_dc if preset is not None else math.nan,
        "chi_default": SoilModel().chi_dc,
    }


def targets_section(f: dict) -> str:
    """The BENCHMARKS.md section of issue 6."""
    c, sp = f["clutter"], f["speed"]
    h = f["head260"]
    cats = ", ".join(f"{k} {v}" for k, v in sorted(c["categories"].items()))
    kinds = ", ".join(f"{k} {v * 100:.0f} %" for k, v in c["by_kind"].items())
    lines = [
        "## Targets (issue 6)",
        "",
        "How: `benchmarks/targets_bench.py`. Sessions of the `pinpoint` preset (markers, soil,",
        "detector drift, reference passes) with one of the thesis' spheres (chrome steel, INOX",
        "420, brass, bronze, aluminium; 10/20/25 mm; depth 1-8 cm; between the markers) per",
        "session; the pipeline's `head_model` (calibrated from the reference sphere pass),",
        "`image_session` and `characterise_targets`. A sphere is matched within the 5 cm halo;",
        "figures over the matched spheres with SNR >= 10. Trajectory from the simulator's truth",
        "(the stage alone) or from the pipeline's markers and navigation (what a user gets).",
        "",
        "| figure | value | goal |",
        "|---|---|---|",
        f"| 1. pinpoint, truth trajectory, {len(f['truth']['seeds'])} sessions | "
        f"{_sphere_cells(f['truth']['calibrated'])} | <= 10 mm, <= 10 mm or 15 %, >= 98 %, "
        "within 20 % |",
        f"| 1. pinpoint, navigated (real marker fixes), {len(f['navigation']['seeds'])} "
        f"sessions | {_sphere_cells(f['navigation']['calibrated'])} | the same |",
        f"| 4. head 260 mm, gain x 1.2, phase +5 deg (session.toml says nominal), calibrated "
        f"from the reference pass, {len(h['seeds'])} sessions | "
        f"{_sphere_cells(h['calibrated'])} | item 1 |",
        f"| 4. the same with the nominal head model | {_sphere_cells(h['nominal'])} | reported |",
        f"| 2. clutter field: {c['n_items']} items ({c['n_threats']} low-metal mines), each "
        f"under its own pinpoint session with soil, truth trajectory: detected | "
        f"{c['n_detected']} (Pd {c['pd'] * 100:.1f} %, CP95 {c['pd_ci95'][0] * 100:.1f}-"
        f"{c['pd_ci95'][1] * 100:.1f} %) | reported |",
        f"| 2. threat recall (detected mines not labelled likely-clutter) | "
        f"**{c['threat_recall'] * 100:.1f} %** (CP95 {c['threat_recall_ci95'][0] * 100:.1f}-"
        f"{c['threat_recall_ci95'][1] * 100:.1f} %) | 100 % |",
        "| 2. (the classifier with `release_clutter=True`; `sweepmap process` holds every "
        "release by default, docs/targets.md) clutter labelled likely-clutter at that recall | "
        f"**{c['clutter_likely_clutter'] * 100:.1f} %** (CP95 "
        f"{c['clutter_likely_clutter_ci95'][0] * 100:.1f}-"
        f"{c['clutter_likely_clutter_ci95'][1] * 100:.1f} %); below the lowest mine's "
        f"p_threat: {c['clutter_below_lowest_threat'] * 100:.1f} % | >= 80 % |",
        f"| 2. ROC AUC (p_threat, detected items) | {c['auc']:.3f} | reported |",
        *_mine_rich_row(f.get("clutter_mines")),
        f"| 2. categories / likely-clutter by kind | {cats} / {kinds} | reported |",
        f"| 2. classifier's own calibration (library draws) | threshold "
        f"{c['classifier']['clutter_threshold']:.4f}, recall {c['classifier']['recall']:.5f} "
        f"(CP95 {c['classifier']['recall_ci95'][0]:.5f}-{c['classifier']['recall_ci95'][1]:.5f}"
        f"), clutter rejection {c['classifier']['clutter_rejection'] * 100:.1f} % | >= 99.9 % |",
        f"| 5. 10-minute pinpoint session ({sp['runs'][0]['n_samples']} detector samples; 20 "
        f"buried items in the preset's 0.30 x 0.16 m patch, which the finder resolves into "
        f"{sp['n_targets']} fitted targets per run), one core, median of {len(sp['runs'])}: "
        f"gridding + finding + inversion + discrimination | **{sp['grid_plus_inversion_s']:.2f} "
        f"s** (slowest run {max(r['grid_s'] + r['targets_s'] for r in sp['runs']):.2f} s; grid "
        f"{sp['grid_s']:.2f} s, targets {sp['targets_s']:.2f} s); "
        f"georeferencing {sp['georef_s']:.2f} s, ground balance {sp['ground_s']:.2f} s | <= 5 s |",
        "",
        *_cwa_lines(f.get("cwa")),
        "Item 3 (height normalisation, thesis Fig. 5.6) is measured by "
        "`tests/test_imaging_normalise.py::test_normalisation_makes_the_uneven_imprint_symmetric`",
        "(its figures are printed in the last section).",
        "",
    ]
    return "\n".join(lines)


def _mine_rich_row(m: dict[str, Any] | None) -> list[str]:
    if not m:
        return []
    return [
        f"| 2. a mine-rich field, {m['n_items']} items ({m['n_threats']} mines), same method "
        f"and classifier: threat recall | **{m['threat_recall'] * 100:.1f} %** (CP95 "
        f"{m['threat_recall_ci95'][0] * 100:.1f}-{m['threat_recall_ci95'][1] * 100:.1f} %); "
        f"clutter likely-clutter {m['clutter_likely_clutter'] * 100:.1f} %; detected "
        f"{m['n_detected']} | 100 % (the reason releases are held by default) |"
    ]


def _cwa_lines(c: dict[str, Any] | None) -> list[str]:
    if not c:
        return []

    def row(values: list[float]) -> str:
        return " | ".join("-" if not np.isfinite(v) else f"{v * 1e3:.1f}" for v in values)

    return [
        f"Minimum detectable chrome-steel ball [mm] against the coil-to-ball-top height "
        f"(CWA 14747 style; `targets.evaluate.detection_curve`: forward model, the ball on the "
        f"axis of greatest sensitivity, detection at {c['k_sigma']:.0f} sigma of the detector "
        "noise and, over soil, of the soil's variability with 1 cm height jitter):",
        "",
        "| height [mm] | " + " | ".join(f"{h * 1e3:.0f}" for h in c["height_m"]) + " |",
        "|---|" + "---|" * len(c["height_m"]),
        "| in air | " + row(c["air_m"]) + " |",
        f"| pinpoint preset soil (chi {c['chi_preset']:.0e}) | " + row(c["soil_preset_m"]) + " |",
        f"| default soil model (chi {c['chi_default']:.0e}) | " + row(c["soil_default_m"]) + " |",
        "",
    ]


def splice(text: str, section: str) -> str:
    """Replace (or append) the issue-6 section of BENCHMARKS.md."""
    start = text.find("## Targets (issue 6)")
    if start < 0:
        marker = "\n## Figures printed by the acceptance tests"
        k = text.find(marker)
        return text + "\n" + section if k < 0 else text[:k] + "\n" + section + text[k:]
    end = text.find("\n## ", start + 5)
    return text[:start] + section + (text[end:] if end >= 0 else "")


if __name__ == "__main__":  # python benchmarks/targets_bench.py: this section alone
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    figures = targets_figures()
    print(json.dumps(figures, indent=2, default=float))
    Path("/tmp/targets_figures.json").write_text(json.dumps(figures, indent=1, default=float))
    md = Path("BENCHMARKS.md")
    md.write_text(splice(md.read_text(), targets_section(figures)))
    print("BENCHMARKS.md: issue-6 section written")
