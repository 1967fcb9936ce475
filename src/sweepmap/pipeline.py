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
from sweepmap.types import Finding, Session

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
) -> Session:
    """Apply the calibration (``--calibration`` or session.toml ``[calibration] file``)."""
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
        return session
    try:
        cal: Calibration = read_calibration(path)
    except CalibrationFileError as exc:
        result.stages["calibration"] = f"failed: {exc}"
        return session
    if cal.raw_units != units:
        result.stages["calibration"] = (
            f"failed: {path} calibrates raw {cal.raw_units} samples but the session's IMU "
            f"is in {units}"
        )
        return session
    try:
        imu = apply_calibration(session.imu, cal)
    except ValueError as exc:
        result.stages["calibration"] = f"failed: {path}: {exc}"
        return session
    write_calibration(cal, out / "calibration.toml")
    result.outputs.append("calibration.toml")
    triads = [n for n in ("accelerometer", "gyroscope", "magnetometer") if getattr(cal, n)]
    result.stages["calibration"] = f"done: {path} ({', '.join(triads)})"
    return replace(session, imu=imu)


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
    session = _stage_calibration(session, calibration, out_dir, result)
    for k, name in enumerate(STAGES[2:], start=2):
        say(name, k / len(STAGES))
        result.stages[name] = "not available in this version"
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
        "seconds": round(result.seconds, 3),
    }
    (result.out_dir / "run.json").write_text(json.dumps(manifest, indent=2) + "\n")
