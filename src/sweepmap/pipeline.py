"""The processing pipeline: ``sweepmap process SESSION --out DIR``.

The only module that imports every stage. Stages run in the data-flow order of
docs/outputs.md (session -> calibration -> markers -> navigation -> imaging -> targets ->
report); each stage that exists writes its outputs, each that does not yet exist is listed as
such in ``run.json`` rather than faked.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from sweepmap import __version__
from sweepmap.calibration.file import CalibrationFileError, read_calibration, write_calibration
from sweepmap.calibration.model import Calibration, apply_calibration
from sweepmap.io.session import SessionError, read_session
from sweepmap.pipeline_config import ImagingSettings, ProcessConfig, load_process_config
from sweepmap.types import Finding, NavigationResult, NavTrajectory, Session

if TYPE_CHECKING:
    import xarray as xr

    from sweepmap.imaging import GroundBalance
    from sweepmap.imaging.quality import QualityReport
    from sweepmap.markers import MarkerConfig, MarkerDetection, TemplateBank
    from sweepmap.navigation import NavigationConfig
    from sweepmap.physics.head import DoubleDHead
    from sweepmap.types import PositionedSamples, Targets

Progress = Callable[[str, float], None]

#: Stage names in data-flow order; the ones without an implementation are reported as such.
STAGES = ("session", "calibration", "markers", "navigation", "imaging", "targets", "report")
#: Stages a run can restart from (``process(from_stage=...)``, ``--from``): the stages before
#: them are taken from the previous run in the same output directory.
RERUN_STAGES = ("imaging", "targets", "report")
#: The navigation checkpoint a rerun reads (the full best trajectory; trajectory.csv holds
#: only position, attitude and position sigma).
NAV_CHECKPOINT = "checkpoints/navigation.npz"


class RerunError(ValueError):
    """A rerun from a stage cannot use the output directory (no previous run, another
    session, or the checkpoint is missing or unreadable)."""


def _session_fingerprint(session: Session) -> str:
    """A content hash of the streams the navigation used (IMU, detector, range times and
    values): a rerun refuses a checkpoint of other data."""
    import hashlib

    import numpy as np

    h = hashlib.sha256()
    arrays: list[np.ndarray] = [session.imu.time, session.imu.acc_i, session.imu.gyro_i]
    if session.detector is not None:
        arrays += [session.detector.time, session.detector.signal]
    if session.range is not None:
        arrays += [session.range.time, session.range.ranges]
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:32]


def _write_nav_checkpoint(
    session: Session,
    nav: NavigationResult,
    out: Path,
    shifts: list[tuple[float, float]] | None = None,
) -> None:
    """``session`` as read; ``shifts`` the detector-clock repairs ``(time, shift_s)`` the
    navigation was made with (:func:`sweepmap.pipeline_clock.apply_shifts`)."""
    import numpy as np

    path = out / NAV_CHECKPOINT
    path.parent.mkdir(exist_ok=True)
    best = nav.best
    arrays = {f.name: getattr(best, f.name) for f in dataclasses.fields(best)}
    np.savez_compressed(
        path,
        fingerprint=np.array(_session_fingerprint(session)),
        smoothed=np.array(nav.smoothed is not None),
        clock_shifts=np.array(shifts or [], float).reshape(-1, 2),
        **arrays,
    )


def _read_nav_checkpoint(session: Session, out: Path) -> tuple[NavTrajectory, Session]:
    """The checkpointed trajectory, and ``session`` (as read) with the detector-clock repairs
    the navigation was made with applied again."""
    import numpy as np

    from sweepmap.pipeline_clock import apply_shifts

    path = out / NAV_CHECKPOINT
    if not path.exists():
        raise RerunError(
            f"{path} is missing: run the whole pipeline into {out} once before a rerun"
        )
    try:
        with np.load(path) as data:
            if str(data["fingerprint"]) != _session_fingerprint(session):
                raise RerunError(
                    f"{path} was made from other data than {session.path}: rerun the whole "
                    "pipeline (without --from)"
                )
            names = [f.name for f in dataclasses.fields(NavTrajectory)]
            traj = NavTrajectory(**{n: np.asarray(data[n]) for n in names})
            shifts = data["clock_shifts"] if "clock_shifts" in data else np.zeros((0, 2))
            return traj, apply_shifts(session, [(float(a), float(b)) for a, b in shifts])
    except (OSError, KeyError, ValueError) as exc:
        if isinstance(exc, RerunError):
            raise
        raise RerunError(f"{path} cannot be read ({exc}): rerun without --from") from None


@dataclass(frozen=True)
class _Checkpoint:
    """The navigation a rerun starts from: its best trajectory as a NavigationResult-like
    object (``best``) for the stages downstream."""

    best: NavTrajectory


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
    #: per-stage figures for run.json (time offset, ground balance, classifier, scores)
    details: dict[str, object] = field(default_factory=dict)
    seconds: float = 0.0
    #: ``time.perf_counter()`` when the run started
    started: float = field(default_factory=time.perf_counter, repr=False)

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
            if session.config.kind == "survey":
                result.notes.append(
                    "calibration: none given, so the IMU's scale factors and misalignments "
                    "are not in the navigation's error model and its sds are optimistic "
                    "(docs/reliability.md); calibrate in the field with `sweepmap calibrate`"
                )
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
    marker_config: MarkerConfig | None = None,
    nav_config: NavigationConfig | None = None,
) -> tuple[MarkerDetection | None, NavigationResult | None, NavigationResult]:
    """Markers and navigation in two passes: (detection, unaided prior, aided navigation).

    The markers' fit takes the head's attitude, height and the shape of its motion over each
    imprint from an unaided navigation pass (good over the fraction of a second an imprint
    lasts, though it drifts over the session); the fixes then aid the final navigation. When
    that prior failed (far fewer fixes than the aided navigation's marker crossings), the
    markers run again with the aided navigation as the motion (:func:`_redetect_if_missed`).
    ``session`` holds the IMU samples as read; ``calibration`` is applied by the navigation.
    Without a detector or markers, the navigation runs unaided (detection and prior None).
    ``marker_config`` and ``nav_config`` are the stages' settings (None: their defaults).
    """

    from sweepmap.markers import detect_markers
    from sweepmap.navigation import NavigationConfig, navigate

    say = progress or (lambda step, fraction: None)
    if session.detector is None or not session.markers:
        return (
            None,
            None,
            navigate(session, None, calibration=calibration, config=nav_config, progress=say),
        )
    if templates is None:
        templates, _ = marker_templates(session)
    prior = navigate(
        session,
        None,
        calibration=calibration,
        config=nav_config,
        progress=lambda s, f: say(f"prior: {s}", f / 3),
    )
    # the filter's own heading sd cannot say this: without a compass the turn ZUPTs and the
    # lever arm make the linearised filter believe it learns the heading (sd 0.08 rad within
    # seconds on pinpoint seed 3, 87 deg off), a known EKF inconsistency along an
    # unobservable direction
    searched = False
    if not prior.heading_referenced:
        det, heading = _search_heading(
            session,
            templates,
            marker_config,
            prior.best,
            lambda s, f: say(f"markers: {s}", (1 + f) / 3),
        )
        if heading is not None:
            nav_config = dataclasses.replace(
                nav_config or NavigationConfig(),
                initial_heading=heading,
                initial_heading_sd=HEADING_SEARCH_SD,
            )
            searched = True
    else:
        det = detect_markers(
            session,
            templates=templates,
            config=marker_config,
            motion=prior.best,
            progress=lambda s, f: say(f"markers: {s}", (1 + f) / 3),
        )
    nav = navigate(
        session,
        det.fixes,
        calibration=calibration,
        config=nav_config,
        progress=lambda s, f: say(f"navigation: {s}", (2 + f) / 3),
    )
    if searched:
        # the searched heading is good to its fine step only, and each fix's precise line
        # runs along the head's x axis in the motion's yaw: a few degrees off, the lines
        # pull the navigation a centimetre off with millimetre sds (pinpoint seed 3, no
        # magnetometer: fix chi-square 17 per fix, 85 % of epochs within 3 sigma). The aided
        # navigation's yaw is pinned by the fixes, so the markers run again on it (chi-square
        # 1.5, 100 %, horizontal RMSE 17 -> 14 mm).
        det, nav = _markers_and_navigation_on(
            nav.best,
            session,
            calibration,
            templates,
            marker_config,
            nav_config,
            lambda s, f: say(f"on the aided heading: {s}", 1.0),
        )
    return _redetect_if_missed(
        session, calibration, templates, marker_config, nav_config, det, prior, nav
    )


#: Heading hypotheses of that search: every this many degrees, then this fine step about
#: the best one [deg].
HEADING_SEARCH_COARSE_DEG = 15.0
HEADING_SEARCH_FINE_DEG = 2.5
#: 1-sigma of the heading found by the search [rad] (2x its fine step), the aided
#: navigation's initial heading sd.
HEADING_SEARCH_SD = math.radians(2.0 * HEADING_SEARCH_FINE_DEG)
#: Fewest fixes for a searched heading to be taken.
HEADING_SEARCH_MIN_FIXES = 3


def _rotated_about_start(traj: NavTrajectory, psi: float) -> NavTrajectory:
    """``traj`` turned by ``psi`` [rad] about the vertical through its first position: the
    same motion under another initial heading (the gyros give the heading's changes only)."""
    import numpy as np

    from sweepmap import rotations

    c, s = math.cos(psi), math.sin(psi)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p0 = traj.position_n[0]
    qz = np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])
    q = rotations.quat_multiply(qz[None, :], traj.quat_nb)
    q = q * np.where(q[:, :1] < 0.0, -1.0, 1.0)
    return dataclasses.replace(
        traj,
        position_n=p0 + (traj.position_n - p0) @ rz.T,
        velocity_n=traj.velocity_n @ rz.T,
        quat_nb=q,
    )


def _search_heading(
    session: Session,
    templates: TemplateBank,
    marker_config: MarkerConfig | None,
    prior: NavTrajectory,
    progress: Progress,
) -> tuple[MarkerDetection, float | None]:
    """The marker detection and initial heading [rad] when nothing references the heading.

    Without a compass the unaided prior's heading is arbitrary, and the marker stage, which
    looks for each marker along the pass's axis in the prior's frame, finds few or no fixes
    (pinpoint seed 3, 40 s: 0 against 32 with a magnetometer). The gyros still give the
    heading's changes, so the prior is turned about its start by each hypothesis (every
    :data:`HEADING_SEARCH_COARSE_DEG`, then every :data:`HEADING_SEARCH_FINE_DEG` within one
    coarse step of the best) and the hypothesis with the most fixes wins (its heading at the
    start is returned); fewer than :data:`HEADING_SEARCH_MIN_FIXES` fixes everywhere: the
    unturned prior's detection and None. Measured on that session: 28 fixes at 75 deg, the
    true turn 86.6 deg, and 15 at the mirror (-90 deg: the other marker's code fits worse).
    """
    from sweepmap import rotations
    from sweepmap.markers import detect_markers

    def detect(psi_deg: float) -> MarkerDetection:
        motion = _rotated_about_start(prior, math.radians(psi_deg))
        return detect_markers(session, templates=templates, config=marker_config, motion=motion)

    coarse = [k * HEADING_SEARCH_COARSE_DEG for k in range(round(360 / HEADING_SEARCH_COARSE_DEG))]
    fine_n = round(HEADING_SEARCH_COARSE_DEG / HEADING_SEARCH_FINE_DEG)
    results: dict[float, MarkerDetection] = {}
    total = len(coarse) + 2 * fine_n
    for i, psi in enumerate(coarse):
        results[psi] = detect(psi)
        progress(f"heading search {psi:.0f} deg", (i + 1) / total)
    best = max(coarse, key=lambda a: len(results[a].fixes))
    for i, k in enumerate([k for k in range(-fine_n, fine_n + 1) if k]):
        psi = best + k * HEADING_SEARCH_FINE_DEG
        results[psi] = detect(psi)
        progress(f"heading search {psi:.1f} deg", (len(coarse) + i + 1) / total)
    best = max(results, key=lambda a: (len(results[a].fixes), -abs(a - best)))
    if len(results[best].fixes) < HEADING_SEARCH_MIN_FIXES:
        return results[0.0], None
    turned = _rotated_about_start(prior, math.radians(best))
    heading = float(rotations.to_euler(turned.quat_nb[:1])[0][0])
    return results[best], heading


#: The marker stage runs again with the aided navigation as its motion when it found fewer
#: fixes than this fraction of the marker crossings that navigation makes within
#: :data:`REDETECT_LATERAL_M`. Measured: 0.54-0.87 on the 20 fault-free 60 s pinpoint seeds
#: of the benchmark (0.54 on seed 9), 0.65-1.1 on area scans, 0.39 after a 1 s gyro hang;
#: the rule is for a prior that failed, so it stays below every fault-free session seen.
REDETECT_BELOW = 0.5
#: Lateral range of the crossings counted [m] (the thesis' identification range).
REDETECT_LATERAL_M = 0.09


def _markers_and_navigation_on(
    motion: NavTrajectory,
    session: Session,
    calibration: Calibration | None,
    templates: TemplateBank,
    marker_config: MarkerConfig | None,
    nav_config: NavigationConfig | None,
    progress: Progress | None = None,
) -> tuple[MarkerDetection, NavigationResult]:
    """The markers with ``motion`` as their prior, then the navigation aided by their fixes:
    the second pass of :func:`markers_and_navigation` (after a heading search) and of
    :func:`_redetect_if_missed`, run on an aided navigation's trajectory."""
    from sweepmap.markers import detect_markers
    from sweepmap.navigation import navigate

    say = progress or (lambda step, fraction: None)
    det = detect_markers(
        session,
        templates=templates,
        config=marker_config,
        motion=motion,
        progress=lambda s, f: say(f"markers: {s}", f),
    )
    nav = navigate(
        session,
        det.fixes,
        calibration=calibration,
        config=nav_config,
        progress=lambda s, f: say(f"navigation: {s}", f),
    )
    return det, nav


def _redetect_if_missed(
    session: Session,
    calibration: Calibration | None,
    templates: TemplateBank,
    marker_config: MarkerConfig | None,
    nav_config: NavigationConfig | None,
    det: MarkerDetection,
    prior: NavigationResult,
    nav: NavigationResult,
) -> tuple[MarkerDetection, NavigationResult, NavigationResult]:
    """The fallback of :func:`markers_and_navigation` for a prior that went wrong.

    The marker fits take the head's motion from the unaided prior; where that prior fails (a
    long IMU gap bridged badly) the fits fail and passes are missed, though the aided
    navigation, carried by the fixes found elsewhere, crosses those markers. Then the marker
    stage runs again with the aided navigation as the motion, and the navigation with its
    fixes; of the two results the one with more marker rows consistent with the inertial
    motion (:func:`sweepmap.pipeline_clock.consistent_marker_rows`) is kept. Without a
    fault the rule does not fire (:data:`REDETECT_BELOW`), and the first result stands: a
    second pass there was measured to lose fixes (55 against 57 on seed 5) or to gain one
    with a worse along-track error (seed 9: 8.5 mm against 7.3 mm).
    """
    import math

    from sweepmap.markers import crossings
    from sweepmap.pipeline_clock import consistent_marker_rows

    expected = crossings(nav.best, session.markers, REDETECT_LATERAL_M)
    if len(det.fixes) >= REDETECT_BELOW * expected:
        return det, prior, nav
    det2, nav2 = _markers_and_navigation_on(
        nav.best, session, calibration, templates, marker_config, nav_config
    )
    if consistent_marker_rows(nav2, -math.inf, math.inf) > consistent_marker_rows(
        nav, -math.inf, math.inf
    ):
        return det2, prior, nav2
    return det, prior, nav


def _stage_markers_navigation(
    session: Session,
    calibration: Calibration | None,
    out: Path,
    result: RunResult,
    progress: Progress,
    config: ProcessConfig,
) -> tuple[Session, NavigationResult | None]:
    """The markers and navigation stages: marker_fixes.csv, detection plots, trajectory.csv,
    nav_status.csv (see :func:`markers_and_navigation`), with the detector's clock checked
    at each gap of its stamps (:mod:`sweepmap.pipeline_clock`). Returns the session with the
    detector's stamps repaired (the input when none was) and the navigation."""
    from sweepmap.markers import plot_detection, write_marker_fixes
    from sweepmap.navigation import write_nav_status, write_trajectory
    from sweepmap.pipeline_clock import check_detector_clock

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

    def run(
        s: Session, p: Progress
    ) -> tuple[MarkerDetection | None, NavigationResult | None, NavigationResult]:
        return markers_and_navigation(
            s,
            calibration,
            templates=templates,
            progress=p,
            marker_config=config.markers,
            nav_config=config.navigation,
        )

    raw = session
    try:
        if templates is None and session.markers and session.detector is not None:
            # no usable templates: navigate unaided rather than not at all
            det, nav = None, _unaided(session, calibration, progress, config)
            shifts: list[tuple[float, float]] = []
        else:
            clock = check_detector_clock(session, run, progress=progress)
            session, det, nav = clock.session, clock.detection, clock.navigation
            shifts = [(c.time, c.shift_s) for c in clock.checks if c.shift_s]
            result.notes.extend(c.describe() for c in clock.checks)
            if clock.checks:
                result.details["detector_clock"] = [dataclasses.asdict(c) for c in clock.checks]
    except ValueError as exc:
        result.stages["navigation"] = f"failed: {exc}"
        return session, None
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
    _write_nav_checkpoint(raw, nav, out, shifts)
    result.outputs += ["trajectory.csv", "nav_status.csv", "nav_resets.csv", NAV_CHECKPOINT]
    fused = ", ".join(f"{s.source} {s.n_fused}/{s.n_fused + s.n_rejected}" for s in nav.sources)
    kind = "smoothed" if nav.smoothed is not None else "filtered"
    aided = "aided by the marker fixes" if det is not None else "without markers"
    result.stages["navigation"] = (
        f"done: {kind}, {aided}, {len(nav.filtered.time)} epochs; fused/considered per "
        f"source: {fused}; {len(nav.resets)} resets"
    )
    _note_imu_runs(
        result, nav.imu_rejected, "imu_rejected", "left out", "the filter bridged them as gaps"
    )
    _note_imu_runs(
        result,
        nav.imu_repaired,
        "imu_repaired",
        "reconstructed",
        "integrated with their error as process noise",
    )
    if det is not None and not nav.heading_referenced:
        from sweepmap import rotations

        why = (
            "navigation: nothing but the markers references the heading (no magnetometer "
            "readings, no site date for the field model, or a field at the start that is not "
            "the site's)"
        )
        n_fix = len(det.fixes)
        if n_fix >= HEADING_SEARCH_MIN_FIXES:
            yaw0 = float(rotations.to_euler(nav.best.quat_nb[:1])[0][0])
            result.notes.append(
                f"{why}: the marker stage searched the heading of its motion prior, and the "
                f"navigation started from the best ({n_fix} fixes; initial heading "
                f"{math.degrees(yaw0):.1f} deg from east)"
            )
        else:
            result.notes.append(
                f"{why}, and the search of the prior's heading found {n_fix} fixes: the "
                "positions are uncertain (docs/markers.md, 'Limits of the inputs')"
            )
    return session, nav


def _note_imu_runs(
    result: RunResult,
    runs: tuple[tuple[float, float, str], ...],
    key: str,
    done: str,
    then: str,
) -> None:
    """A run.json note and ``details.navigation[key]`` for runs of IMU samples the navigation
    treated specially (``NavigationResult.imu_rejected``, ``imu_repaired``)."""
    if not runs:
        return
    reasons = ", ".join(sorted({r for _, _, r in runs}))
    span = sum(b - a for a, b, _ in runs)
    result.notes.append(
        f"navigation: {len(runs)} run(s) of IMU samples {done} ({reasons}; {span:.2f} s in "
        f"all): {then}"
    )
    details = result.details.setdefault("navigation", {})
    details[key] = [[a, b, r] for a, b, r in runs]  # type: ignore[index]


def _unaided(
    session: Session, calibration: Calibration | None, progress: Progress, config: ProcessConfig
) -> NavigationResult:
    from sweepmap.navigation import navigate

    return navigate(
        session, None, calibration=calibration, config=config.navigation, progress=progress
    )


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
    config: ProcessConfig | Path | None = None,
    from_stage: str | None = None,
) -> RunResult:
    """Run every available stage on a session and write the outputs into ``out_dir``.

    ``calibration`` is a calibration file (``sweepmap calibrate``); without it the session's
    ``[calibration] file`` is used, if any. ``config`` is a configuration file or object
    (:mod:`sweepmap.pipeline_config`, docs/configuration.md); None: every default.

    ``from_stage`` (one of :data:`RERUN_STAGES`) reruns that stage and the ones after it on a
    previous run in ``out_dir``: the navigation is read from its checkpoint
    (:data:`NAV_CHECKPOINT`, refused when it was made from other data), the previous run.json
    keeps the upstream stages' status and figures. "targets" recomputes the imaging from
    the checkpointed trajectory (deterministic: the same maps) before the targets; "report"
    redraws the report from the files in ``out_dir``. The configuration of the rerun applies
    to the stages it runs.

    Raises
    ------
    SessionError
        When the session cannot be read (its findings name file, column and row); nothing is
        written then but ``run.json`` with the findings.
    ConfigError
        When the configuration file cannot be used (nothing is written then).
    RerunError
        When ``from_stage`` is given and ``out_dir`` holds no usable previous run (nothing
        is written then).
    """
    say = progress or (lambda step, fraction: None)
    t0 = time.perf_counter()
    if from_stage is not None:
        return _rerun(Path(session_path), Path(out_dir), from_stage, say, calibration, config, t0)
    config_path = None
    if isinstance(config, str | Path):
        config_path, config = Path(config), load_process_config(config)
    cfg = config if config is not None else ProcessConfig()
    out_dir.mkdir(parents=True, exist_ok=True)
    result = RunResult(Path(session_path), Path(out_dir), started=t0)
    if config_path is not None:
        (out_dir / "config.toml").write_text(config_path.read_text())
        result.outputs.append("config.toml")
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
    session, nav = _stage_markers_navigation(
        session, cal, out_dir, result, _stage_progress(say, 2, 2), cfg
    )
    result.accuracy = _accuracy(session, nav)
    imaging = _stage_imaging(session, nav, out_dir, result, _stage_progress(say, 4), cfg)
    _stage_targets(session, imaging, out_dir, result, _stage_progress(say, 5), cfg)
    say("report", 6 / len(STAGES))
    _stage_report(session, out_dir, result)
    say("done", 1.0)
    _write_manifest(result, t0)
    return result


@dataclass(frozen=True)
class ImagingResult:
    """What the imaging stage made of a session (:func:`image_session`).

    Attributes
    ----------
    samples : PositionedSamples -- georeferenced, as read (not balanced).
    balance : GroundBalance -- fitted; ``balance.transform(samples)`` is what was gridded.
    balanced : PositionedSamples -- that.
    maps : xarray.Dataset -- the grid of ``balanced``.
    head : DoubleDHead -- the head model used (calibrated from a reference sphere when the
        session has one).
    head_info : dict -- how the head model was obtained (for run.json).
    notes : list of str
    quality : QualityReport -- the areas whose data cannot be analysed
        (:func:`sweepmap.imaging.quality.problem_areas`).
    """

    samples: PositionedSamples
    balance: GroundBalance
    balanced: PositionedSamples
    maps: xr.Dataset
    head: DoubleDHead
    head_info: dict[str, object]
    notes: list[str]
    quality: QualityReport


def head_model(session: Session, time_offset: float = 0.0) -> tuple[DoubleDHead, dict[str, object]]:
    """The head model for imaging and inversion, and how it was obtained.

    The nominal head of session.toml, calibrated (gain, phase, effective diameter) from a
    reference pass over a known sphere when the session has one (``reference/`` lab-stand
    recording with its known geometry; docs/targets.md). ``time_offset`` [s] puts the
    reference's detector stamps on its trajectory's clock (the same detector: the survey's
    estimated offset).
    """
    from sweepmap.physics.head import build_head
    from sweepmap.targets.headcal import HeadCalibration

    nominal = session.config.head
    for name, ref in session.references.items():
        if ref.detector is None or ref.truth is None or len(ref.truth.targets) != 1:
            continue
        if ref.markers:
            continue
        cal = HeadCalibration(time_offset=time_offset).fit(ref, nominal)
        info: dict[str, object] = {"source": f"reference pass {name!r}", **cal.summary()}
        return cal.head_, info
    return build_head(nominal), {"source": "nominal head of session.toml (no reference sphere)"}


def image_session(
    session: Session,
    trajectory: NavTrajectory,
    head: DoubleDHead | None = None,
    settings: ImagingSettings | None = None,
) -> ImagingResult:
    """Georeference, ground-balance and grid a session's detector samples.

    The clocks' offset is estimated (docs/imaging.md); a session without sweeps in opposite
    directions keeps its stamps, with a note. Saturated samples are flagged from the readings
    (``full_scale_v="auto"``). ``head`` None: :func:`head_model` with the estimated offset.
    ``settings``: the grid (None: :class:`~sweepmap.pipeline_config.ImagingSettings`).
    """
    from sweepmap.imaging import GroundBalance, balance_carriers, georeference, grid_samples
    from sweepmap.imaging.georef import flag_uncertain_positions
    from sweepmap.imaging.quality import problem_areas

    if session.detector is None:
        raise ValueError("the session has no detector stream")
    notes: list[str] = []
    try:
        samples = georeference(session.detector, trajectory, full_scale_v="auto")
    except ValueError as exc:
        notes.append(f"imaging: time offset not estimated ({exc}); 0 used")
        samples = georeference(session.detector, trajectory, time_offset=0.0, full_scale_v="auto")
    st = settings or ImagingSettings()
    samples = flag_uncertain_positions(samples, st.max_position_sd)
    if head is None:
        head, info = head_model(session, samples.time_offset)
    else:
        info = {"source": "given"}
    balance = GroundBalance().fit(samples, head)
    if not balance.soil_estimated_:
        notes.append(
            "imaging: the soil was not estimated (imprints cover most of the survey); only the "
            "baseline was removed, the inversion fits the soil around each target"
        )
    balanced = balance.transform(samples)
    if samples.carriers:
        balanced, _ = balance_carriers(samples, balanced, head)
    maps = grid_samples(
        balanced,
        spacing=st.spacing,
        method=st.method,
        fill_radius=st.fill_radius,
    )
    footprint = st.area_footprint or head.config.diameter_m / 2
    quality = problem_areas(samples, footprint_m=footprint)
    return ImagingResult(samples, balance, balanced, maps, head, info, notes, quality)


def _stage_imaging(
    session: Session,
    nav: NavigationResult | None,
    out: Path,
    result: RunResult,
    progress: Progress,
    config: ProcessConfig,
) -> ImagingResult | None:
    """Georeferencing, ground balance, gridding: maps.nc, maps.png (docs/imaging.md)."""
    if session.detector is None:
        result.stages["imaging"] = "skipped: the session has no detector stream"
        return None
    if session.config.kind == "lab-stand":
        # its coil-object geometry is the stand's, known; the head (and its IMU) stays put
        result.stages["imaging"] = (
            "skipped: a lab-stand session is a reference pass (the stand's known geometry "
            "positions it, not the navigation)"
        )
        return None
    if nav is None:
        result.stages["imaging"] = "not run: no navigation"
        return None
    import numpy as np

    from sweepmap.imaging import coverage_gaps, plot_maps, write_maps
    from sweepmap.imaging.quality import write_areas

    try:
        progress("imaging: georeferencing, head model, ground balance, gridding", 0.0)
        imaging = image_session(session, nav.best, settings=config.imaging)
    except ValueError as exc:
        sd = np.hypot(nav.best.position_sd_n[:, 0], nav.best.position_sd_n[:, 1])
        worse = float(np.mean(~(sd <= config.imaging.max_position_sd))) if sd.size else 1.0
        why = (
            f"; the navigation's horizontal sd exceeds {config.imaging.max_position_sd:g} m "
            f"over {worse:.0%} of the session: the whole survey cannot be analysed"
            if worse > 0.5
            else ""
        )
        result.stages["imaging"] = f"failed: {exc}{why}"
        return None
    result.notes += imaging.notes
    samples, balance, maps, head_info = (
        imaging.samples,
        imaging.balance,
        imaging.maps,
        imaging.head_info,
    )
    write_maps(maps, out / "maps.nc")
    plot_maps(maps, out / "maps.png", trajectory=nav.best, title="signal maps")
    result.outputs += ["maps.nc", "maps.png"]
    gaps = coverage_gaps(maps)
    flags = np.bincount(np.asarray(samples.flag != 0, dtype=np.int64), minlength=2)
    result.details["imaging"] = {
        "head": head_info,
        "time_offset_s": samples.time_offset,
        "time_offset_sd_s": samples.time_offset_sd,
        "samples_positioned": int(flags[0]),
        "samples_flagged": int(flags[1]),
        "ground_balance": {
            "soil_estimated": bool(balance.soil_estimated_),
            "inlier_fraction": float(balance.inlier_.mean()),
            "soil_phase_rad": float(balance.soil_phase_),
            "soil_rms_v": float(balance.soil_rms_v_),
            "residual_soil_v": float(balance.residual_soil_v_),
            "noise_sd_v": float(balance.noise_sd_v_),
        },
        "covered_fraction": gaps.covered_fraction,
        "gaps": len(gaps.gaps),
        "cannot_analyse": imaging.quality.summary(),
    }
    write_areas(imaging.quality, out / "cannot_analyse.csv")
    result.outputs.append("cannot_analyse.csv")
    if imaging.quality.areas:
        result.notes.append(
            f"imaging: {len(imaging.quality.areas)} area(s) cannot be analysed "
            f"({sum(a.area_m2 for a in imaging.quality.areas):.3f} m2; "
            + ", ".join(sorted({a.reason for a in imaging.quality.areas}))
            + "): cannot-analyse rows in the dig list"
        )
    if imaging.quality.unpositioned:
        n_un = sum(n for _, _, n in imaging.quality.unpositioned)
        result.notes.append(f"imaging: {n_un} detector samples have no position (flagged)")
    result.stages["imaging"] = (
        f"done: {int(flags[0])} samples positioned, {int(flags[1])} flagged; time offset "
        f"{samples.time_offset * 1e3:.1f} +- {samples.time_offset_sd * 1e3:.1f} ms; "
        f"{head_info['source']}"
    )
    return imaging


def _stage_targets(
    session: Session,
    imaging: ImagingResult | None,
    out: Path,
    result: RunResult,
    progress: Progress,
    config: ProcessConfig,
) -> None:
    """Anomalies, inversion, discrimination: targets.csv (the dig list)."""
    if imaging is None:
        result.stages["targets"] = "not run: no maps"
        return
    from sweepmap.targets import ThreatClassifier, load_library
    from sweepmap.targets.output import with_areas, write_targets
    from sweepmap.targets.run import characterise_targets

    ts = config.targets
    try:
        classifier = None
        if ts.library:  # a site's own items: a classifier of its own
            library = load_library(ts.library)
            classifier = ThreatClassifier(
                library=library,
                head=imaging.head.config,
                carriers_hz=tuple(sorted(imaging.balanced.carriers)),
            ).fit()
        analysis = characterise_targets(
            imaging.balanced,
            imaging.maps,
            imaging.head,
            markers=session.markers,
            classifier=classifier,
            threshold_sigma=ts.threshold_sigma,
            clutter_v=ts.clutter_v,
            fit_radius=ts.fit_radius,
            merge_radius=ts.merge_radius,
            release_clutter=ts.release_clutter,
            soil_shape=imaging.balance.height_law(imaging.balanced),
            progress=progress,
        )
    except ValueError as exc:
        result.stages["targets"] = f"failed: {exc}"
        return
    t = with_areas(analysis.targets, imaging.quality)
    write_targets(t, out / "targets.csv")
    result.outputs.append("targets.csv")
    _write_normalised_maps(imaging, analysis.targets, out, result, config.imaging.reference_height)
    counts = {c: int((t.category == c).sum()) for c in sorted(set(t.category.tolist()))}
    result.details["targets"] = {"classifier": analysis.classifier.summary(), "categories": counts}
    if analysis.spectra is not None:
        result.details["targets"]["spectral_carriers_hz"] = [  # type: ignore[index]
            float(f) for f in analysis.spectra.frequencies_hz
        ]
    if session.truth is not None:
        result.details["targets"]["against_truth"] = _target_accuracy(session, t, ts.halo)  # type: ignore[index]
    listed = ", ".join(f"{v} {k}" for k, v in counts.items()) or "none"
    result.stages["targets"] = f"done: {len(t)} targets ({listed})"


def _write_normalised_maps(
    imaging: ImagingResult,
    targets: Targets,
    out: Path,
    result: RunResult,
    reference_height: float,
) -> None:
    """maps_normalised.nc/.png: the maps at the reference height, through the forward model
    about the fitted targets (docs/imaging.md section 4)."""
    from sweepmap.imaging import grid_samples, normalise_about_objects, plot_maps, write_maps

    norm = normalise_about_objects(
        imaging.balanced, imaging.head, targets.position_n, reference_height=reference_height
    )
    e, n = imaging.maps["easting"].values, imaging.maps["northing"].values
    step = float(imaging.maps.attrs["spacing"])
    region = (e[0] - step / 2, e[-1] + step / 2, n[0] - step / 2, n[-1] + step / 2)
    maps = grid_samples(
        norm,
        spacing=step,
        region=region,
        reference_height=reference_height,
    )
    write_maps(maps, out / "maps_normalised.nc")
    title = f"maps at {reference_height * 100:.0f} cm (height-normalised)"
    plot_maps(maps, out / "maps_normalised.png", title=title)
    result.outputs += ["maps_normalised.nc", "maps_normalised.png"]


def _target_accuracy(session: Session, targets: object, halo: float) -> dict[str, object]:
    """Targets against the simulator's truth (halo 5 cm)."""
    from sweepmap.targets.evaluate import score_targets

    assert session.truth is not None
    score = score_targets(targets, session.truth.targets, halo=halo)  # type: ignore[arg-type]
    return {
        "halo_m": score.halo,
        "n_truth": score.n_truth,
        "n_detected": score.n_detected,
        "n_false": score.n_false,
        "pd": score.pd,
        "pd_ci95": list(score.pd_ci95),
        "pinpoint_rmse_m": score.pinpoint_rmse,
        "depth_rmse_m": score.depth_rmse,
        "material_accuracy": score.material_accuracy,
        "auc": score.auc,
        "threat_recall": score.threat_recall,
        "clutter_rejection": score.clutter_rejection,
    }


def _stage_report(session: Session, out: Path, result: RunResult) -> None:
    """Coaching, GIS exports and report.html, from the files written so far."""
    from sweepmap.report import write_coaching, write_gis, write_report

    try:
        files = write_coaching(out, session)
        if session.config.site is not None:
            files += write_gis(out, session.config.site)
        _write_manifest(result, result.started)  # the report reads run.json
        files.append(write_report(out, site=session.config.site, truth=session.truth).name)
    except (ValueError, OSError) as exc:
        result.stages["report"] = f"failed: {exc}"
        return
    result.outputs += files
    result.stages["report"] = f"done: {len(files)} files"


def _stage_progress(say: Progress, k: int, width: int = 1) -> Progress:
    """The progress of stages ``k .. k + width - 1``, their fraction mapped into their slice."""
    n = len(STAGES)
    return lambda step, f: say(step, (k + width * min(max(f, 0.0), 1.0)) / n)


def _rerun(
    session_path: Path,
    out_dir: Path,
    from_stage: str,
    say: Progress,
    calibration: Path | None,
    config: ProcessConfig | Path | None,
    t0: float,
) -> RunResult:
    """``process(from_stage=...)``: the stages from ``from_stage`` on a previous run."""
    if from_stage not in RERUN_STAGES:
        raise RerunError(
            f"cannot rerun from {from_stage!r}; choose one of {', '.join(RERUN_STAGES)} "
            "(the earlier stages need the whole run)"
        )
    manifest_path = out_dir / "run.json"
    try:
        previous = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as exc:
        raise RerunError(
            f"{manifest_path} cannot be read ({exc}): run the whole pipeline into {out_dir} first"
        ) from None
    if isinstance(config, str | Path):
        config = load_process_config(config)
    cfg = config if config is not None else ProcessConfig()
    session = read_session(session_path)
    traj, session = _read_nav_checkpoint(session, out_dir)
    result = RunResult(session_path, out_dir, started=t0)
    first = STAGES.index(from_stage)
    old_stages = previous.get("stages", {})
    for name in STAGES[:first]:
        if name in old_stages:
            result.stages[name] = str(old_stages[name])
    result.stages["session"] = "done"
    result.findings.extend(session.findings)
    result.accuracy = dict(previous.get("accuracy_against_truth", {}))
    # the figures of the stages not rerun stay; those rerun are written anew
    rerun = set(STAGES[first:])
    result.details = {k: v for k, v in previous.get("details", {}).items() if k not in rerun}
    result.outputs = [str(o) for o in previous.get("outputs", [])]
    result.notes.append(
        f"rerun from the {from_stage} stage on the previous run in {out_dir} "
        f"(navigation from {NAV_CHECKPOINT})"
    )
    if from_stage in ("imaging", "targets"):
        nav = _Checkpoint(traj)
        imaging = _stage_imaging(
            session,
            nav,  # type: ignore[arg-type]
            out_dir,
            result,
            _stage_progress(say, 4),
            cfg,
        )
        if from_stage == "targets":
            result.notes.append("imaging recomputed from the checkpointed trajectory")
        _stage_targets(session, imaging, out_dir, result, _stage_progress(say, 5), cfg)
    say("report", 6 / len(STAGES))
    _stage_report(session, out_dir, result)
    result.outputs = list(dict.fromkeys(result.outputs))
    say("done", 1.0)
    _write_manifest(result, t0)
    return result


def _write_manifest(result: RunResult, t0: float) -> None:
    result.seconds = time.perf_counter() - t0
    manifest = {
        "sweepmap": __version__,
        "session": str(result.session_path),
        "stages": result.stages,
        "outputs": result.outputs,
        "findings": [str(f) for f in result.findings],
        "accuracy_against_truth": result.accuracy,
        "details": result.details,
        "notes": result.notes,
        "seconds": round(result.seconds, 3),
    }
    text = json.dumps(_finite(manifest), indent=2, allow_nan=False)
    (result.out_dir / "run.json").write_text(text + "\n")


def _finite(value: object) -> object:
    """``value`` with NaN and inf floats (and numpy scalars) as JSON can hold them: null."""
    import math

    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, str):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
