"""The processing pipeline: ``sweepmap process SESSION --out DIR``.

The only module that imports every stage. Stages run in the data-flow order of
docs/outputs.md (session -> calibration -> markers -> navigation -> imaging -> targets ->
report); each stage that exists writes its outputs, each that does not yet exist is listed as
such in ``run.json`` rather than faked.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from sweepmap import __version__
from sweepmap.calibration.file import CalibrationFileError, read_calibration, write_calibration
from sweepmap.calibration.model import Calibration, apply_calibration
from sweepmap.io.session import SessionError, read_session
from sweepmap.types import Finding, MarkerFixes, NavigationResult, Session

Progress = Callable[[str, float], None]

#: Stage names in data-flow order; the ones without an implementation are reported as such.
STAGES = ("session", "calibration", "markers", "navigation", "imaging", "targets", "report")


@dataclass
class RunResult:
    """What a processing run did: per stage 'done' / 'not available' / 'failed: ...'."""

    session_path: Path
    out_dir: Path
    stages: dict[str, str] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    #: errors against truth when the session is simulated (name -> value, SI)
    accuracy: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def failed(self) -> bool:
        """True when a stage failed."""
        return any(status.startswith("failed") for status in self.stages.values())


def _stage_session(session_path: Path, out: Path, result: RunResult) -> Session:
    session = read_session(session_path)
    result.findings.extend(session.findings)
    lines = [str(f) for f in session.findings] or ["no findings"]
    (out / "findings.txt").write_text("\n".join(lines) + "\n")
    result.outputs.append("findings.txt")
    return session


def _stage_calibration(
    session: Session, calibration_path: Path | None, out: Path, result: RunResult
) -> tuple[Session, Calibration | None]:
    """Apply the calibration (``--calibration`` or session.toml ``[calibration] file``).

    Returns the session with calibrated IMU samples and the calibration (None when none was
    given or it failed).
    """
    path = calibration_path
    if path is None and session.config.calibration_file and session.path is not None:
        path = session.path / session.config.calibration_file
    units = session.config.imu.units
    if path is None:
        if units == "counts":
            result.stages["calibration"] = (
                "failed: the IMU is in raw counts and no calibration was given "
                "(make one with: sweepmap calibrate CALIBRATION_SESSION --out calib.toml)"
            )
        else:
            result.stages["calibration"] = "skipped: no calibration given, SI samples used as read"
        return session, None
    try:
        cal: Calibration = read_calibration(path)
    except CalibrationFileError as exc:
        result.stages["calibration"] = f"failed: {exc}"
        return session, None
    if cal.raw_units != units:
        result.stages["calibration"] = (
            f"failed: {path} calibrates raw {cal.raw_units} samples but the session's IMU "
            f"is in {units}"
        )
        return session, None
    try:
        imu = apply_calibration(session.imu, cal)
    except ValueError as exc:
        result.stages["calibration"] = f"failed: {path}: {exc}"
        return session, None
    write_calibration(cal, out / "calibration.toml")
    result.outputs.append("calibration.toml")
    triads = [n for n in ("accelerometer", "gyroscope", "magnetometer") if getattr(cal, n)]
    result.stages["calibration"] = f"done: {path} ({', '.join(triads)})"
    return replace(session, imu=imu), cal


#: Detection plots written per run (the first accepted passes and the first rejections).
MAX_DETECTION_PLOTS = 8


def _stage_markers(
    session: Session, out: Path, result: RunResult, progress: Progress
) -> MarkerFixes | None:
    """Detect, identify and localise the marker passes; write marker_fixes.csv and plots."""
    from sweepmap.markers import (
        LearnedTemplates,
        PhysicsTemplates,
        detect_markers,
        plot_detection,
        write_marker_fixes,
    )

    if session.detector is None:
        result.stages["markers"] = "skipped: the session has no detector stream"
        return None
    if not session.markers:
        result.stages["markers"] = "skipped: the session has no markers.toml"
        return None
    codes = {m.code for m in session.markers}
    learned_codes = {
        m.code for ref in session.references.values() for m in ref.markers if ref.detector
    }
    try:
        # measured imprints (the thesis' way) when every marker code has a reference pass:
        # they absorb a head that differs from the nominal model
        if codes <= learned_codes:
            bank = (
                LearnedTemplates()
                .fit(session.references, session.markers, session.config.head)
                .bank_
            )
            source = "templates learned from the reference passes"
        else:
            bank = PhysicsTemplates().fit(session.config.head, session.markers).bank_
            source = "physics templates of the nominal head"
        det = detect_markers(
            session, templates=bank, progress=lambda step, f: progress(f"markers: {step}", f)
        )
    except ValueError as exc:
        result.stages["markers"] = f"failed: {exc}"
        return None
    write_marker_fixes(det.fixes, out / "marker_fixes.csv")
    result.outputs.append("marker_fixes.csv")
    plots = out / "markers"
    plots.mkdir(exist_ok=True)
    import matplotlib.pyplot as plt

    accepted = [d for d in det.detections if d.accepted][: MAX_DETECTION_PLOTS // 2]
    rejected = list(det.rejected)[: MAX_DETECTION_PLOTS - len(accepted)]
    for k, d in enumerate(sorted(accepted + rejected, key=lambda d: float(d.params[0]))):
        name = f"markers/detection_{k:02d}_{d.marker_id}.png"
        plt.close(plot_detection(session, det, d, out / name))
        result.outputs.append(name)
    result.stages["markers"] = (
        f"done: {len(det.fixes)} fixes from {det.n_candidates} candidates "
        f"({len(det.rejected)} rejected; {source}; noise {det.noise_v * 1e3:.1f} mV, "
        f"floor {det.amplitude_floor_v:.3f} V)"
    )
    return det.fixes


def _stage_navigation(
    session: Session,
    calibration: Calibration | None,
    fixes: MarkerFixes | None,
    out: Path,
    result: RunResult,
    progress: Progress,
) -> NavigationResult | None:
    """Filter and smooth the coil-centre trajectory; write trajectory.csv and nav_status.csv.

    ``session`` holds the IMU samples as read: the navigation applies ``calibration`` itself
    (and takes its process noise from the calibration's noise figures).
    """
    from sweepmap.navigation import navigate, write_nav_status, write_trajectory

    try:
        nav = navigate(
            session,
            fixes,
            calibration=calibration,
            progress=lambda step, f: progress(f"navigation: {step}", f),
        )
    except ValueError as exc:
        result.stages["navigation"] = f"failed: {exc}"
        return None
    write_trajectory(nav, out / "trajectory.csv")
    write_nav_status(nav, out / "nav_status.csv")
    result.outputs += ["trajectory.csv", "nav_status.csv", "nav_resets.csv"]
    fused = ", ".join(f"{s.source} {s.n_fused}/{s.n_fused + s.n_rejected}" for s in nav.sources)
    kind = "smoothed" if nav.smoothed is not None else "filtered"
    result.stages["navigation"] = (
        f"done: {kind}, {len(nav.filtered.time)} epochs; fused/considered per source: {fused}; "
        f"{len(nav.resets)} resets"
    )
    return nav


def _accuracy(session: Session, nav: NavigationResult | None) -> dict[str, float]:
    """Errors against the simulator's truth (a real session has none): coil-centre RMSEs."""
    if session.truth is None or nav is None:
        return {}
    import numpy as np

    traj = nav.best
    tt = session.truth.trajectory
    truth = np.column_stack([np.interp(traj.time, tt.time, tt.position_n[:, k]) for k in range(3)])
    err = traj.position_n - truth
    horiz = np.hypot(err[:, 0], err[:, 1])
    return {
        "horizontal_rmse_m": float(np.sqrt(np.mean(horiz**2))),
        "horizontal_p95_m": float(np.percentile(horiz, 95)),
        "vertical_rmse_m": float(np.sqrt(np.mean(err[:, 2] ** 2))),
    }


def process(
    session_path: Path,
    out_dir: Path,
    progress: Progress | None = None,
    calibration: Path | None = None,
) -> RunResult:
    """Run every available stage on a session and write the outputs into ``out_dir``.

    ``calibration`` is a calibration file (``sweepmap calibrate``); without it the session's
    ``[calibration] file`` is used, if any.

    Raises
    ------
    SessionError
        When the session cannot be read (its findings name file, column and row); nothing is
        written then but ``run.json`` with the findings.
    """
    say = progress or (lambda step, fraction: None)
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    result = RunResult(Path(session_path), Path(out_dir))
    try:
        say("session", 0.0)
        session = _stage_session(Path(session_path), out_dir, result)
        result.stages["session"] = "done"
    except SessionError as exc:
        result.stages["session"] = "failed: the session has errors"
        result.findings.extend(exc.findings)
        _write_manifest(result, t0)
        raise
    say("calibration", 1 / len(STAGES))
    calibrated, cal = _stage_calibration(session, calibration, out_dir, result)
    if result.failed:
        for name in STAGES[2:]:
            result.stages[name] = "not run: an upstream stage failed"
        say("done", 1.0)
        _write_manifest(result, t0)
        return result
    stage_say = _stage_progress(say, 2)
    fixes = _stage_markers(calibrated, out_dir, result, stage_say)
    say("navigation", 3 / len(STAGES))
    nav = _stage_navigation(session, cal, fixes, out_dir, result, _stage_progress(say, 3))
    result.accuracy = _accuracy(session, nav)
    for k, name in enumerate(STAGES[4:], start=4):
        say(name, k / len(STAGES))
        result.stages[name] = "not available in this version"
    say("done", 1.0)
    _write_manifest(result, t0)
    return result


def _stage_progress(say: Progress, k: int) -> Progress:
    """The progress of stage ``k``, its own fraction mapped into the stage's slice."""
    n = len(STAGES)
    return lambda step, f: say(step, (k + min(max(f, 0.0), 1.0)) / n)


def _write_manifest(result: RunResult, t0: float) -> None:
    result.seconds = time.perf_counter() - t0
    manifest = {
        "sweepmap": __version__,
        "session": str(result.session_path),
        "stages": result.stages,
        "outputs": result.outputs,
        "findings": [str(f) for f in result.findings],
        "accuracy_against_truth": result.accuracy,
        "seconds": round(result.seconds, 3),
    }
    (result.out_dir / "run.json").write_text(json.dumps(manifest, indent=2) + "\n")
