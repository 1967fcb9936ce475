"""Issue 7, acceptance 4: do a multi-tone survey's spectral features help the classifier?

Clutter fields like the issue-6 benchmark's (``targets_bench.clutter_items``: the simulator's
clutter mix, every ``threat_every``-th item a low-metal mine, depths 1-10 cm, random tilts),
each item alone under a 25 s ``pinpoint`` session with the preset's soil and markers, now
with a multi-tone detector: the main carrier ``[head] frequency_hz`` (8170 Hz) plus
``CARRIERS_HZ``, every carrier with the head's current and the detector's noise, drift and
ADC (``[detector] carriers_hz``, docs/simulator.md). Positions from truth, so that only the
discrimination differs. Each session is imaged once (every carrier ground-balanced and
gridded) and characterised twice on the same samples: ``spectral=False`` (the issue-6
classifier on the main carrier) and ``spectral=True`` (its features plus the spectral ones,
:mod:`sweepmap.targets.spectral`).

The figure is the clutter rejection at 100 % threat recall: the fraction of detected clutter
items whose p_threat is below the lowest p_threat of any detected mine (the threshold that
would still dig every mine of this field), with the AUC and the classifier's own
likely-clutter figures beside it.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: the survey's extra carriers [Hz]: octaves below the main 8170 Hz, within the 0.5-10 kHz
#: span of the thesis' sinc excitation (section 5.1.2)
CARRIERS_HZ = (1021.0, 2042.0, 4085.0)


def _imaged_item(spec: Any, seed: int) -> tuple[Any, Any]:
    """One item alone under a 25 s multi-tone pinpoint session, imaged on the truth
    trajectory: (session, ImagingResult)."""
    from sweepmap.pipeline import image_session
    from sweepmap.sim.scenario import RandomTargets, load_scenario
    from sweepmap.sim.simulate import simulate
    from sweepmap.sim.truth import truth_navigation

    sc = load_scenario("pinpoint", seed=seed, duration_s=25.0)
    sc = replace(
        sc,
        targets=(spec,),
        random_targets=RandomTargets(),
        reference_passes=(),
        detector=replace(sc.detector, carriers_hz=CARRIERS_HZ),
    )
    session = simulate(sc)
    return session, image_session(session, truth_navigation(session, sc))


def _one_item(args: tuple[int, Any, int]) -> dict[str, Any]:
    from sweepmap.targets import characterise_targets, match_targets

    k, spec, seed = args
    session, im = _imaged_item(spec, seed)
    row: dict[str, Any] = {
        "k": k,
        "kind": spec.kind,
        "material": spec.material,
        "threat": bool(spec.threat),
        "depth_m": spec.depth_m,
    }
    assert session.truth is not None
    for name, spectral in (("single", False), ("spectral", True)):
        a = characterise_targets(
            im.balanced,
            im.maps,
            im.head,
            markers=session.markers,
            soil_shape=im.balance.height_law(im.balanced),
            release_clutter=True,  # the classifier's own figure (the product holds releases)
            spectral=spectral,
        )
        t = a.targets
        m = match_targets(t.position_n[:, 0], t.position_n[:, 1], session.truth.targets, halo=0.05)
        j = int(m.target_of_truth[0])
        row[f"{name}_detected"] = j >= 0
        if j >= 0:
            row[f"{name}_p"] = float(t.p_threat[j])
            row[f"{name}_category"] = str(t.category[j])
            row[f"{name}_snr"] = float(t.snr[j])
            if spectral and a.spectra is not None and spec.kind == "sphere":
                row["spectral_z"] = _sphere_spectral_z(a, j, spec)
    return row


def _sphere_spectral_z(a: Any, j: int, spec: Any) -> list[float]:
    """Error over sd of a ball's spectral features against its true spectrum (a ball is
    isotropic: the fixed-position fit's moment is its polarisability at every carrier)."""
    from sweepmap.physics import objects
    from sweepmap.targets.classify import MeasurementNoise, spectral_features

    k = int(a.fit_index[j])
    ball = objects.make_object(spec.kind, spec.material, spec.diameter_m)
    freqs = (a.spectra.main_hz, *a.spectra.frequencies_hz)
    true = np.array([ball.moment_tensor(f)[0, 0] for f in freqs])
    want = spectral_features(true[:1], true[None, 1:])[0]
    got = a.spectra.features()[k]
    noise = a.classifier.noise or MeasurementNoise()
    sd = noise.spectral_sd(np.array([a.targets.snr[j]]), a.spectra.ratio_snr[k][None])[0]
    err = got - want
    err[1::2] = np.angle(np.exp(1j * err[1::2]))
    return [float(v) for v in err / sd]


def _scores(rows: list[dict[str, Any]], name: str) -> dict[str, Any]:
    from sweepmap.targets.classify import clopper_pearson
    from sweepmap.targets.evaluate import roc_curve

    det = [r for r in rows if r[f"{name}_detected"] and np.isfinite(r.get(f"{name}_p", np.nan))]
    threats = [r for r in det if r["threat"]]
    clutter = [r for r in det if not r["threat"]]
    p_min = min((r[f"{name}_p"] for r in threats), default=math.nan)
    below = sum(r[f"{name}_p"] < p_min for r in clutter)
    score = np.array([r[f"{name}_p"] for r in det], float)
    positive = np.array([r["threat"] for r in det], bool)
    _, tpr, fpr = roc_curve(score, positive)
    released = sum(r[f"{name}_category"] == "likely-clutter" for r in clutter)
    kept = sum(r[f"{name}_category"] != "likely-clutter" for r in threats)
    return {
        "n_detected": len(det),
        "n_threats": len(threats),
        "n_clutter": len(clutter),
        "rejection_at_full_recall": below / max(len(clutter), 1),
        "rejection_ci95": clopper_pearson(below, len(clutter)),
        "auc": float(np.trapezoid(tpr, fpr)),
        "likely_clutter": released / max(len(clutter), 1),
        "threat_recall": kept / max(len(threats), 1),
        "lowest_threat_p": p_min,
    }


#: the fields: (item seed, first session seed). The first is the field this section has
#: always used; the second an independent one (other items, other sessions)
FIELDS = ((7, 900), (13, 7000))


def _field(
    n_items: int, threat_every: int, processes: int, seed: int, session_seed: int
) -> dict[str, Any]:
    from targets_bench import clutter_items

    items = clutter_items(n_items, threat_every, seed=seed)
    with mp.get_context("spawn").Pool(processes) as pool:
        rows = pool.map(_one_item, [(k, s, session_seed + k) for k, s in enumerate(items)])
    z = np.array([r["spectral_z"] for r in rows if "spectral_z" in r], float).reshape(-1, 6)
    return {
        "seed": seed,
        "session_seed": session_seed,
        "n_mines": sum(s.threat for s in items),
        "z": z,
        "single": _scores(rows, "single"),
        "spectral": _scores(rows, "spectral"),
    }


def spectral_figures(
    n_items: int = 120, threat_every: int = 6, processes: int = 2
) -> dict[str, Any]:
    """Acceptance 4 of issue 7 over clutter fields of ``n_items`` (see the module docstring)."""
    fields = [_field(n_items, threat_every, processes, s, s0) for s, s0 in FIELDS]
    z = np.concatenate([f.pop("z") for f in fields])
    return {
        "n_items": n_items,
        "carriers_hz": list(CARRIERS_HZ),
        "fields": fields,
        "n_balls_z": len(z),
        "ball_z_rms": [
            float(np.sqrt(np.nanmean(z[:, 0::2] ** 2))),
            float(np.sqrt(np.nanmean(z[:, 1::2] ** 2))),
        ],
        "ball_z_median_abs": [
            float(np.nanmedian(np.abs(z[:, 0::2]))),
            float(np.nanmedian(np.abs(z[:, 1::2]))),
        ],
    }


def spectral_section(f: dict[str, Any]) -> str:
    """The BENCHMARKS.md section of :func:`spectral_figures`."""

    def pct(x: float) -> str:
        return f"{100 * x:.1f} %"

    def ci(c: tuple[float, float]) -> str:
        return f"(95 % CI {100 * c[0]:.0f}-{100 * c[1]:.0f} %)"

    rows = []
    for fld in f["fields"]:
        s, m = fld["single"], fld["spectral"]
        gain = m["rejection_at_full_recall"] - s["rejection_at_full_recall"]
        verdict = "improves" if gain > 0 else "does NOT improve"
        name = f"field {fld['seed']} ({fld['n_mines']} mines)"
        rows += [
            f"| {name}: clutter rejection at 100 % threat recall | "
            f"{pct(s['rejection_at_full_recall'])} {ci(s['rejection_ci95'])} | "
            f"**{pct(m['rejection_at_full_recall'])}** {ci(m['rejection_ci95'])} | "
            f"spectral {verdict} ({100 * gain:+.1f} points) |",
            f"| the same: lowest p_threat of a detected mine | {s['lowest_threat_p']:.3f} | "
            f"{m['lowest_threat_p']:.3f} | reported |",
            f"| the same: AUC of p_threat (detected items) | {s['auc']:.3f} | {m['auc']:.3f} | "
            "reported |",
            f"| the same: classifier's likely-clutter (release on) among detected clutter / "
            f"threat recall of that rule | {pct(s['likely_clutter'])} / "
            f"{pct(s['threat_recall'])} | {pct(m['likely_clutter'])} / "
            f"{pct(m['threat_recall'])} | reported / 100 % |",
            f"| the same: detected mines / clutter | {s['n_threats']} / {s['n_clutter']} | "
            f"{m['n_threats']} / {m['n_clutter']} | |",
        ]
    carriers = ", ".join(f"{c:.0f}" for c in f["carriers_hz"])
    table = "\n".join(rows)
    zr, zp = f["ball_z_rms"]
    mr, mp_ = f["ball_z_median_abs"]
    return f"""## Spectral discrimination on a multi-tone survey (issue 7, acceptance 4)

How: `benchmarks/spectral_bench.py`. Two clutter fields of {f["n_items"]} items each (every
sixth a low-metal mine, the rest the simulator's clutter mix; item seeds
{" and ".join(str(s) for s, _ in FIELDS)}, other sessions), each item alone under a 25 s
`pinpoint` session with soil and markers and a multi-tone detector (8170 Hz plus {carriers} Hz,
each carrier with the head's current and the detector's noise); positions from truth. Every
session is imaged once and characterised twice on the same samples: the issue-6 classifier
and tensor likelihood on the main carrier, and the same with the spectral ratios
(`log10 |M_c / M_0|` and `arg(M_c / M_0)` per carrier, `sweepmap.targets.spectral`) in both.
"Rejection at 100 % recall": detected clutter below the lowest p_threat of any detected mine.

| figure | main carrier only | with spectral features | goal |
|---|---|---|---|
{table}
| the spectral noise model (`MeasurementNoise.spectral_sd`) on the {f["n_balls_z"]} detected balls of both fields (a ball's true spectrum is known): error / sd, RMS (median abs), ratio / phase | | {zr:.2f} ({mr:.2f}) / {zp:.2f} ({mp_:.2f}) | ~1 (0.67 for a normal) |
"""


#: the field that measured ``MeasurementNoise.spectral_rand``: other items and sessions than
#: :data:`FIELDS`
CALIBRATION_FIELD = (11, 5000)


def _calibration_item(args: tuple[int, Any, int]) -> list[list[float]]:
    """Relative errors times the ratio SNR of one item's spectral ratios against its true
    spectrum (the parts' ``trace / 3``; exact for a ball)."""
    from sweepmap.sim.targets import target_parts
    from sweepmap.targets import characterise_targets, match_targets

    _, spec, seed = args
    session, im = _imaged_item(spec, seed)
    a = characterise_targets(
        im.balanced, im.maps, im.head, markers=session.markers,
        soil_shape=im.balance.height_law(im.balanced),
    )
    assert session.truth is not None and a.spectra is not None
    t = a.targets
    j = int(match_targets(t.position_n[:, 0], t.position_n[:, 1], session.truth.targets,
                          halo=0.05).target_of_truth[0])
    if j < 0:
        return []
    i = int(a.fit_index[j])
    freqs = (a.spectra.main_hz, *a.spectra.frequencies_hz)
    parts = target_parts(spec)
    true = np.array([sum(np.trace(q.moment_n(f)) for q in parts) / 3.0 for f in freqs])
    err = (a.spectra.moment[i] / a.spectra.moment_main[i]) / (true[1:] / true[0])
    snr_r = a.spectra.ratio_snr[i]
    return [[float(np.log(abs(e)) * s), float(np.angle(e) * s)] for e, s in zip(err, snr_r, strict=True)]


def spectral_noise_calibration(n_items: int = 120, processes: int = 2) -> dict[str, float]:
    """What ``MeasurementNoise.spectral_rand`` stands for, measured on
    :data:`CALIBRATION_FIELD`: RMS and median absolute of the relative error of the spectral
    ratios times their SNR, magnitude and phase (``python benchmarks/spectral_bench.py
    --calibrate``; about 4 minutes on two cores)."""
    from targets_bench import clutter_items

    seed, session_seed = CALIBRATION_FIELD
    items = clutter_items(n_items, 6, seed=seed)
    with mp.get_context("spawn").Pool(processes) as pool:
        rows = pool.map(_calibration_item, [(k, s, session_seed + k) for k, s in enumerate(items)])
    u = np.array([v for r in rows for v in r], float).reshape(-1, 2)
    u = u[np.all(np.isfinite(u), axis=1)]
    return {
        "n_ratios": len(u),
        "magnitude_rms": float(np.sqrt(np.mean(u[:, 0] ** 2))),
        "phase_rms": float(np.sqrt(np.mean(u[:, 1] ** 2))),
        "magnitude_median_abs": float(np.median(np.abs(u[:, 0]))),
        "phase_median_abs": float(np.median(np.abs(u[:, 1]))),
    }


if __name__ == "__main__":
    import json

    if "--calibrate" in sys.argv:
        print(json.dumps(spectral_noise_calibration(), indent=2))
        raise SystemExit(0)
    figures = spectral_figures()
    print(json.dumps(figures, indent=2, default=float))
    print(spectral_section(figures))
