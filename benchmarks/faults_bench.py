"""The pipeline's response to each injected fault (issue 10): figures for BENCHMARKS.md.

The scenarios are those of tests/test_reliability_faults.py (one catalogue, imported from
there): the `pinpoint` preset, 60 s, seed 5, the calibrated ADIS16405, one fault each,
through the marker stage, navigation and imaging as ``sweepmap process`` runs them.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _catalogue() -> tuple[Any, dict[str, tuple[Any, ...]], dict[str, str]]:
    sys.path.insert(0, str(ROOT / "tests"))
    import test_reliability_faults as cat

    faults: dict[str, tuple[Any, ...]] = {"none": ()}
    faults.update(cat.HONEST)
    faults.update({k: v[0] for k, v in cat.OPEN.items()})
    kind = {k: "meets" for k in cat.HONEST} | {k: "open" for k in cat.OPEN}
    kind["none"] = "reference"
    return cat, faults, kind


def faults_figures() -> dict[str, Any]:
    """Run every fault scenario once; errors of the smoothed coil centre after 5 s."""
    cat, faults, kind = _catalogue()
    rows: dict[str, Any] = {}
    for name, spec in faults.items():
        t0 = time.perf_counter()
        run = cat._run(spec)
        traj, truth = run.nav.best, run.session.truth
        t = np.asarray(traj.time)
        m = t > 5.0
        p = np.column_stack(
            [
                np.interp(t[m], truth.trajectory.time, truth.trajectory.position_n[:, k])
                for k in (0, 1)
            ]
        )
        e = traj.position_n[m, :2] - p
        tel = run.nav.telemetry
        pos = tel.source == "marker_position"
        q = run.imaging.quality if run.imaging is not None else None
        rows[name] = {
            "outcome": kind[name],
            "faults": [f.describe() for f in spec],
            "within_3_sigma": cat._within_3_sigma(run),
            "rmse_m": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
            "median_sd_m": float(np.median(np.hypot(*traj.position_sd_n[m, :2].T))),
            "fixes": 0 if run.detection is None else len(run.detection.fixes.time),
            "fix_rows_fused": int(tel.fused[pos].sum()),
            "fix_rows_rejected": int((tel.status[pos] == 0).sum()),
            "resets": len(run.nav.resets),
            "imu_rejected_runs": len(run.nav.imu_rejected),
            "imu_rejected_s": float(sum(b - a for a, b, _ in run.nav.imu_rejected)),
            "imu_repaired_runs": len(run.nav.imu_repaired),
            "imu_repaired_s": float(sum(b - a for a, b, _ in run.nav.imu_repaired)),
            "imaging": "done" if run.imaging is not None else "failed",
            "samples_flagged": None
            if run.imaging is None
            else int((run.imaging.samples.flag != 0).sum()),
            "areas": None if q is None else sorted({a.reason for a in q.areas}),
            "area_m2": None if q is None else float(sum(a.area_m2 for a in q.areas)),
            "seconds": time.perf_counter() - t0,
        }
        print(name, rows[name], flush=True)
    # the same preset without a calibration (the IMU's scale factors and misalignments unmodelled)
    from sweepmap.pipeline import markers_and_navigation
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    uncal = []
    for seed in range(1, 5):
        session = simulate(load_scenario("pinpoint", seed=seed, duration_s=cat.DURATION_S))
        _, _, nav = markers_and_navigation(session, None)
        run = cat.Run(session, None, nav, None, session, ())
        traj, truth = nav.best, session.truth
        t = np.asarray(traj.time)
        m = t > 5.0
        p = np.column_stack(
            [
                np.interp(t[m], truth.trajectory.time, truth.trajectory.position_n[:, k])
                for k in (0, 1)
            ]
        )
        e = traj.position_n[m, :2] - p
        uncal.append(
            {
                "seed": seed,
                "within_3_sigma": cat._within_3_sigma(run),
                "rmse_m": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
            }
        )
        print("uncalibrated", uncal[-1], flush=True)
    return {"rows": rows, "uncalibrated": uncal, "seed": cat.SEED, "duration_s": cat.DURATION_S}


def faults_section(figures: dict[str, Any]) -> str:
    """The Markdown section."""
    lines = [
        "## Faults: the pipeline's response (issue 10)",
        "",
        "| fault | outcome | within 3 sigma | horizontal RMSE | median sd | marker fix rows fused / rejected | IMU runs left out; reconstructed | flagged samples | cannot-analyse areas |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in figures["rows"].items():
        areas = (
            "imaging failed"
            if r["areas"] is None
            else (", ".join(r["areas"]) + f" ({r['area_m2']:.2f} m^2)" if r["areas"] else "none")
        )
        imu = (
            f"{r['imu_rejected_runs']} ({r['imu_rejected_s']:.2f} s)"
            if r["imu_rejected_runs"]
            else "0"
        )
        if r.get("imu_repaired_runs"):
            imu += f"; {r['imu_repaired_runs']} reconstructed ({r['imu_repaired_s']:.2f} s)"
        lines.append(
            f"| {name} | {r['outcome']} | {r['within_3_sigma'] * 100:.1f} % | "
            f"{r['rmse_m'] * 1e3:.1f} mm | {r['median_sd_m'] * 1e3:.1f} mm | "
            f"{r['fix_rows_fused']} / {r['fix_rows_rejected']} | {imu} | "
            f"{r['samples_flagged'] if r['samples_flagged'] is not None else '-'} | {areas} |"
        )
    unc = figures.get("uncalibrated") or []
    if unc:
        w = [u["within_3_sigma"] * 100 for u in unc]
        r = [u["rmse_m"] * 1e3 for u in unc]
        lines.append(
            f"| no calibration (seeds {unc[0]['seed']}-{unc[-1]['seed']}, no fault) | open | "
            f"{min(w):.0f}-{max(w):.0f} % | {min(r):.0f}-{max(r):.0f} mm | | | | | |"
        )
    lines += [
        "",
        f"How: `benchmarks/faults_bench.py` runs each scenario of "
        f"`tests/test_reliability_faults.py` once: the `pinpoint` preset, "
        f"{figures['duration_s']:.0f} s, seed {figures['seed']}, the ADIS16405 calibrated from "
        "the `calibration` preset, one fault from `sweepmap.sim.faults`, through "
        "`pipeline_clock.check_detector_clock` (the markers and navigation) and "
        "`image_session`. 'within 3 sigma': the fraction of "
        "epochs after the 5 s static whose smoothed easting and northing errors are both "
        "within 3 of their sds (the tests ask >= 90 % for the faults marked 'meets'); RMSE "
        "and sd of the smoothed horizontal coil-centre position. 'open': the sigma is not "
        "honest yet (docs/reliability.md says why). IMU runs: left out (bridged as gaps) and "
        "reconstructed (clipped runs, `navigation.screen`). Fix rows: two per fix (along and "
        "across the marker).",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    print(faults_section(faults_figures()))
