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
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from sweepmap import __version__
from sweepmap.calibration.file import CalibrationFileError, read_calibration, write_calibration
from sweepmap.calibration.model import Calibration, apply_calibration
from sweepmap.io.session import SessionError, read_session
from sweepmap.types import Finding, NavigationResult, Session

if TYPE_CHECKING:
    from sweepmap.markers import MarkerDetection, TemplateBank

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
) -> Calibration | None:
    """Check the calibration (``--calibration`` or session.toml ``[calibration] file``)
    against the session and return it (None when none was given or it failed); the stages
    downstream apply it."""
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
        return None
    try:
        cal: Calibration = read_calibration(path)
    except CalibrationFileError as exc:
        result.stages["calibration"] = f"failed: {exc}"
        return None
    if cal.raw_units != units:
        result.stages["calibration"] = (
            f"failed: {path} calibrates raw {cal.raw_units} samples but the session's IMU "
            f"is in {units}"
        )
        return None
    try:
        apply_calibration(session.imu, cal)
    except ValueError as exc:
        result.stages["calibration"] = f"failed: {path}: {exc}"
        return None
    write_calibration(cal, out / "calibration.toml")
    result.outputs.append("calibration.toml")
    triads = [n for n in ("accelerometer", "gyroscope", "magnetometer") if getattr(cal, n)]
    result.stages["calibration"] = f"done: {path} ({', '.join(triads)})"
    return cal


#: Detection plots written per run (the first accepted passes and the first rejections).
MAX_DETECTION_PLOTS = 8


def marker_templates(session: Session) -> tuple[TemplateBank, str]:
    """The template bank for a session's markers and what it was built from.

    Measured imprints (the thesis' way) when every marker code has a reference pass: they
    absorb a head that differs from the nominal model; else the physics model of the nominal
    head of session.toml.
    """
    from sweepmap.markers import LearnedTemplates, PhysicsTemplates

    codes = {m.code for m in session.markers}
    learned_codes = {
        m.code for ref in session.references.values() for m in ref.markers if ref.detector
    }
    if codes <= learned_codes:
        learned = LearnedTemplates().fit(session.references, session.markers, session.config.head)
        return learned.bank_, "templates learned from the reference passes"
    physics = PhysicsTemplates().fit(session.config.head, session.markers)
    return physics.bank_, "physics templates of the nominal head"


def markers_and_navigation(
    session: Session,
    calibration: Calibration | None,
    *,
    templates: TemplateBank | None = None,
    progress: Progress | None = None,
) -> tuple[MarkerDetection | None, NavigationResult | None, NavigationResult]:
    """Markers and navigation in two passes: (detection, unaided prior, aided navigation).

    The markers' fit takes the head's attitude, height and the shape of its motion over each
    imprint from an unaided navigation pass (good over the fraction of a second an imprint
    lasts, though it drifts over the session); the fixes then aid the final navigation.
    ``session`` holds the IMU samples as read; ``calibration`` is applied by the navigation.
    Without a detector or markers, the navigation runs unaided (detection and prior None).
    """
    from sweepmap.markers import detect_markers
    from sweepmap.navigation import navigate

    say = progress or (lambda step, fraction: None)
    if session.detector is None or not session.markers:
        return None, None, navigate(session, None, calibration=calibration, progress=say)
    if templates is None:
        templates, _ = marker_templates(session)
    prior = navigate(
        session, None, calibration=calibration, progress=lambda s, f: say(f"prior: {s}", f / 3)
    )
    det = detect_markers(
        session,
        templates=templates,
        motion=prior.best,
        progress=lambda s, f: say(f"markers: {s}", (1 + f) / 3),
    )
    nav = navigate(
        session,
        det.fixes,
        calibration=calibration,
        progress=lambda s, f: say(f"navigation: {s}", (2 + f) / 3),
    )
    return det, prior, nav


def _stage_markers_navigation(
    session: Session,
    calibration: Calibration | None,
    out: Path,
    result: RunResult,
    progress: Progress,
) -> NavigationResult | None:
    """The markers and navigation stages: marker_fixes.csv, detection plots, trajectory.csv,
    nav_status.csv (see :func:`markers_and_navigation`)."""
    from sweepmap.markers import plot_detection, write_marker_fixes
    from sweepmap.navigation import write_nav_status, write_trajectory

    source = ""
    templates = None
    if session.detector is None:
        result.stages["markers"] = "skipped: the session has no detector stream"
    elif not session.markers:
        result.stages["markers"] = "skipped: the session has no markers.toml"
    else:
        try:
            templates, source = marker_templates(session)
        except ValueError as exc:
            result.stages["markers"] = f"failed: {exc}"
    try:
        if templates is None and session.markers and session.detector is not None:
            # no usable templates: navigate unaided rather than not at all
            det, nav = None, _unaided(session, calibration, progress)
        else:
            det, _, nav = markers_and_navigation(
                session, calibration, templates=templates, progress=progress
            )
    except ValueError as exc:
        result.stages["navigation"] = f"failed: {exc}"
        return None
    if det is not None:
        write_marker_fixes(det.fixes, out / "marker_fixes.csv")
        result.outputs.append("marker_fixes.csv")
        (out / "markers").mkdir(exist_ok=True)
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
    write_trajectory(nav, out / "trajectory.csv")
    write_nav_status(nav, out / "nav_status.csv")
    result.outputs += ["trajectory.csv", "nav_status.csv", "nav_resets.csv"]
    fused = ", ".join(f"{s.source} {s.n_fused}/{s.n_fused + s.n_rejected}" for s in nav.sources)
    kind = "smoothed" if nav.smoothed is not None else "filtered"
    aided = "aided by the marker fixes" if det is not None else "without markers"
    result.stages["navigation"] = (
        f"done: {kind}, {aided}, {len(nav.filtered.time)} epochs; fused/considered per "
        f"source: {fused}; {len(nav.resets)} resets"
    )
    return nav


def _unaided(
    session: Session, calibration: Calibration | None, progress: Progress
) -> NavigationResult:
    from sweepmap.navigation import navigate

    return navigate(session, None, calibration=calibration, progress=progress)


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
    cal = _stage_calibration(session, calibration, out_dir, result)
    if result.failed:
        for name in STAGES[2:]:
            result.stages[name] = "not run: an upstream stage failed"
        say("done", 1.0)
        _write_manifest(result, t0)
        return result
    # the navigation applies the calibration itself (and takes its noise figures)
    nav = _stage_markers_navigation(session, cal, out_dir, result, _stage_progress(say, 2, 2))
    result.accuracy = _accuracy(session, nav)
    for k, name in enumerate(STAGES[4:], start=4):
        say(name, k / len(STAGES))
        result.stages[name] = "not available in this version"
    say("done", 1.0)
    _write_manifest(result, t0)
    return result


def _stage_progress(say: Progress, k: int, width: int = 1) -> Progress:
    """The progress of stages ``k .. k + width - 1``, their fraction mapped into their slice."""
    n = len(STAGES)
    return lambda step, f: say(step, (k + width * min(max(f, 0.0), 1.0)) / n)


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
