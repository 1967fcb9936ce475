"""The detector clock check: is a gap in the detector's stamps a dropout or a clock jump?

Each stream of a session is stamped by the logger as it arrives (docs/session-format.md).
A jump of the detector's clock against the IMU's (a restart of its interface, a
resynchronisation, a buffer flushed late) leaves a gap in the detector's stamps exactly like
a dropout of samples does, and the stamps alone cannot tell the two apart. What follows the
gap can: after a jump of ``d`` every marker transit is stamped ``d`` late, so each fix places
the head where it was ``d`` earlier. At a sweep speed of 0.5 m/s, 0.2 s is 10 cm along the
sweep, some twenty times a fix's sigma, and the transit speed disagrees with the inertial
speed of the moment. With one time offset for the session the navigation fuses those fixes
and its sigma no longer holds (docs/reliability.md, "detector clock jump").

The test. For each gap whose excess over the median sample period is at least
:data:`MIN_GAP_S`, the markers and the navigation run under both hypotheses: the stamps
kept (a dropout), and the stamps from the gap on moved back by its excess (a jump; the
sample after the gap then follows the one before it by one period). The navigation's own
innovations score each hypothesis: the marker rows (position and speed) after the gap, up
to the next gap, whose normalised innovation squared is below :data:`CONSISTENT_NIS`
(3 sigma). The hypothesis with more such rows wins; a tie (no marker passed, or both
fare alike) keeps the stamps. Gaps are tested in time order, each given the decisions
before it, at most :data:`MAX_GAPS` of them (each costs one more run of the markers and
the navigation); later gaps keep their stamps and are reported as untested.

A segment with no marker pass cannot be tested: its stamps are kept, and a jump there
would displace its imprints by the jump times the sweep speed (the imaging stage's single
time offset cannot follow it). That limit is reported with the decision.

Hand-written: this is a decision between two runs of sweepmap's own stages.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np

from sweepmap.io.validate import gap_rows
from sweepmap.types import NavigationResult, Session

if TYPE_CHECKING:
    from sweepmap.markers import MarkerDetection

Progress = Callable[[str, float], None]
#: The markers and navigation of one session: (detection, unaided prior, aided navigation).
Passes = tuple["MarkerDetection | None", NavigationResult | None, NavigationResult]

#: A gap whose excess over the sample period is shorter than this [s] is not tested: a jump
#: of 20 ms moves a fix by 1 cm at 0.5 m/s, about a fix's own sigma.
MIN_GAP_S: Final = 0.02
#: At most this many gaps are tested (in time order; each costs one more run).
MAX_GAPS: Final = 4
#: A marker row is consistent with the inertial motion below this normalised innovation
#: squared (3 sigma of one degree of freedom).
CONSISTENT_NIS: Final = 9.0
#: The marker sources whose rows score a hypothesis.
SCORED_SOURCES: Final = ("marker_position", "marker_speed")


@dataclass(frozen=True)
class ClockCheck:
    """One gap of the detector's stamps and what the test made of it.

    Attributes
    ----------
    time : float, s -- the first stamp after the gap, as read.
    excess_s : float, s -- the gap minus one median sample period.
    decision : str -- "dropout" (the stamps kept), "clock jump" (the stamps from ``time``
        on moved back by ``excess_s``) or "untested" (beyond :data:`MAX_GAPS`, kept).
    consistent_kept, consistent_moved : int -- the marker rows after the gap consistent
        with the inertial motion under each hypothesis (-1: not tested).
    """

    time: float
    excess_s: float
    decision: str
    consistent_kept: int
    consistent_moved: int

    @property
    def shift_s(self) -> float:
        """What was subtracted from the stamps from ``time`` on [s]."""
        return self.excess_s if self.decision == "clock jump" else 0.0

    def describe(self) -> str:
        """One line for run.json and the report."""
        head = f"detector stamps: gap of {self.excess_s:.3f} s at {self.time:.2f} s"
        if self.decision == "untested":
            return f"{head}: not tested (more than {MAX_GAPS} gaps), stamps kept"
        tail = (
            f"{self.consistent_kept} consistent marker rows with the stamps kept, "
            f"{self.consistent_moved} with them moved back"
        )
        if self.decision == "clock jump":
            return f"{head}: a clock jump, the later stamps moved back by it ({tail})"
        if self.consistent_kept == self.consistent_moved == 0:
            return f"{head}: no marker passed after it, stamps kept (a jump there is not seen)"
        return f"{head}: a dropout, stamps kept ({tail})"


@dataclass(frozen=True)
class ClockResult:
    """Output of :func:`check_detector_clock`.

    Attributes
    ----------
    session : Session -- with the detector's stamps repaired (the input when none was).
    checks : tuple of ClockCheck -- one per gap found, in time order.
    detection, prior, navigation -- the markers and navigation of the chosen hypothesis
        (as :func:`sweepmap.pipeline.markers_and_navigation` returns them).
    """

    session: Session
    checks: tuple[ClockCheck, ...]
    detection: MarkerDetection | None
    prior: NavigationResult | None
    navigation: NavigationResult


def detector_gaps(time: np.ndarray, min_gap_s: float = MIN_GAP_S) -> list[tuple[int, float]]:
    """``(row, excess)`` of each gap in the stamps: the row after it and the gap's excess over
    one median sample period [s], for gaps :func:`~sweepmap.io.validate.gap_rows` finds
    whose excess is at least ``min_gap_s``."""
    t = np.asarray(time, float)
    rows = gap_rows(t)
    if rows.size == 0:
        return []
    period = float(np.median(np.diff(t)))
    out = []
    for i in rows:
        excess = float(t[i] - t[i - 1]) - period
        if excess >= min_gap_s:
            out.append((int(i), excess))
    return out


def shift_detector(session: Session, row: int, shift_s: float) -> Session:
    """The session with the detector's stamps from ``row`` on moved back by ``shift_s``."""
    det = session.detector
    if det is None or shift_s == 0.0:
        return session
    t = np.array(det.time, float)
    t[row:] -= shift_s
    return dataclasses.replace(session, detector=dataclasses.replace(det, time=t))


def apply_shifts(session: Session, shifts: list[tuple[float, float]]) -> Session:
    """Apply ``(time, shift_s)`` repairs (``ClockCheck.time``, ``ClockCheck.shift_s``) found
    before: each moves the stamps from ``time`` (as read) on back by ``shift_s``."""
    det = session.detector
    if det is None:
        return session
    raw = np.asarray(det.time, float)
    for t, s in shifts:
        if s:
            session = shift_detector(session, int(np.searchsorted(raw, t)), s)
    return session


def consistent_marker_rows(nav: NavigationResult, t_start: float, t_end: float) -> int:
    """Marker rows (:data:`SCORED_SOURCES`) fused-at in ``[t_start, t_end)`` whose NIS is
    below :data:`CONSISTENT_NIS` (rejected rows count by their innovation too)."""
    tel = nav.telemetry
    m = np.isin(tel.source, SCORED_SOURCES) & (tel.time >= t_start) & (tel.time < t_end)
    nis = tel.innovation[m] ** 2 / tel.innovation_variance[m]
    return int(np.sum(np.isfinite(nis) & (nis < CONSISTENT_NIS)))


def check_detector_clock(
    session: Session,
    run: Callable[[Session, Progress], Passes],
    *,
    progress: Progress | None = None,
    min_gap_s: float = MIN_GAP_S,
    max_gaps: int = MAX_GAPS,
) -> ClockResult:
    """Markers and navigation with the detector's clock checked at every gap of its stamps.

    Parameters
    ----------
    session : Session -- as read.
    run : callable ``(session, progress) -> (detection, prior, navigation)`` -- the markers
        and navigation (:func:`sweepmap.pipeline.markers_and_navigation` with its settings).
    progress : callable ``(step, fraction)`` or None
    min_gap_s : float, s -- shorter gaps are not tested (:data:`MIN_GAP_S`).
    max_gaps : int -- at most this many gaps are tested.

    Returns
    -------
    ClockResult
        Without a detector, markers, or gaps: one run, no checks.
    """
    say = progress or (lambda step, fraction: None)
    det = session.detector
    gaps = [] if det is None or not session.markers else detector_gaps(det.time, min_gap_s)
    n_runs = 1 + min(len(gaps), max_gaps)

    def stage(k: int) -> Progress:
        label = "" if k == 0 else f"clock check {k}/{n_runs - 1}: "
        return lambda s, f: say(f"{label}{s}", (k + f) / n_runs)

    best = run(session, stage(0))
    if not gaps:
        return ClockResult(session, (), *best)
    assert det is not None
    raw = np.asarray(det.time, float)
    checks: list[ClockCheck] = []
    current = session
    shifted = 0.0  # the stamps after the gaps decided so far moved back by this much
    for k, (row, excess) in enumerate(gaps):
        t_gap = float(raw[row])
        if k >= max_gaps:
            checks.append(ClockCheck(t_gap, excess, "untested", -1, -1))
            continue
        t_next = float(raw[gaps[k + 1][0]]) if k + 1 < len(gaps) else np.inf
        kept_start = t_gap - shifted
        kept = consistent_marker_rows(best[2], kept_start - 1e-9, t_next - shifted)
        candidate = shift_detector(current, row, excess)
        alt = run(candidate, stage(k + 1))
        moved = consistent_marker_rows(
            alt[2], kept_start - excess - 1e-9, t_next - shifted - excess
        )
        if moved > kept:
            checks.append(ClockCheck(t_gap, excess, "clock jump", kept, moved))
            current, best, shifted = candidate, alt, shifted + excess
        else:
            checks.append(ClockCheck(t_gap, excess, "dropout", kept, moved))
    return ClockResult(current, tuple(checks), *best)


__all__ = [
    "CONSISTENT_NIS",
    "MAX_GAPS",
    "MIN_GAP_S",
    "ClockCheck",
    "ClockResult",
    "apply_shifts",
    "check_detector_clock",
    "consistent_marker_rows",
    "detector_gaps",
    "shift_detector",
]
