"""Summary of a session for ``sweepmap inspect``: :func:`inspect_session`, :func:`render_inspect`.

The summary is built even when the session has errors: every stream that could be read is
described (rows, time span, median rate, gaps, value ranges), and the findings follow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table
from rich.text import Text

from sweepmap.conventions import TIME, UNITS
from sweepmap.io.session import SessionLoader, StreamInfo
from sweepmap.io.validate import gap_rows
from sweepmap.types import Finding, HeadConfig, SiteConfig

__all__ = ["InspectReport", "StreamSummary", "inspect_session", "render_inspect"]

_EXTRA_UNITS = {"speed": "m/s", "height": "m", "lateral_offset": "m"}


@dataclass(frozen=True)
class StreamSummary:
    """One table of a session.

    Attributes
    ----------
    name : str
        "imu", "detector", "range", "inclinometer", "truth/trajectory", "truth/marker_passes".
    file : str
        File relative to the session directory.
    rows : int
    start, end : float or None
        First and last time [s] (None without a usable time column).
    duration_s : float or None
        ``end - start`` [s].
    rate_hz : float or None
        1 / median time step [Hz].
    gaps : int
        Time steps longer than two median steps (0 when the time column is not clean).
    ranges : dict of str to (float, float)
        Column -> (min, max) over finite values (NaN, NaN for a column with none).
    ok : bool
        No error was found in the table.
    """

    name: str
    file: str
    rows: int
    start: float | None
    end: float | None
    duration_s: float | None
    rate_hz: float | None
    gaps: int
    ranges: dict[str, tuple[float, float]]
    ok: bool = True


@dataclass(frozen=True)
class InspectReport:
    """What :func:`inspect_session` found.

    Attributes
    ----------
    path : Path
    format, kind : str or None
        From session.toml (None when missing or invalid).
    site : SiteConfig or None
    head : HeadConfig or None
    imu_units : str or None
    range_sensors : int
        Number of ``[[range_sensor]]`` entries.
    calibration_file : str or None
    markers : int
        Number of valid ``[[marker]]`` entries.
    references : dict of str to InspectReport
        Reference passes by name.
    truth : bool
        Whether a truth/ directory is present.
    streams : tuple of StreamSummary
    findings : tuple of Finding
        All findings, those of the reference passes included.
    """

    path: Path
    format: str | None
    kind: str | None
    site: SiteConfig | None
    head: HeadConfig | None
    imu_units: str | None
    range_sensors: int
    calibration_file: str | None
    markers: int
    references: dict[str, InspectReport] = field(default_factory=dict)
    truth: bool = False
    streams: tuple[StreamSummary, ...] = ()
    findings: tuple[Finding, ...] = ()

    @property
    def errors(self) -> tuple[Finding, ...]:
        """The error-level findings."""
        return tuple(f for f in self.findings if f.severity == "error")

    @property
    def warnings(self) -> tuple[Finding, ...]:
        """The warning-level findings."""
        return tuple(f for f in self.findings if f.severity == "warning")

    @property
    def ok(self) -> bool:
        """No errors (warnings allowed)."""
        return not self.errors


def _summarise(info: StreamInfo) -> StreamSummary:
    time = info.columns.get(TIME)
    start = end = duration = rate = None
    gaps = 0
    if time is not None and time.size:
        finite = time[np.isfinite(time)]
        if finite.size:
            start, end = float(finite[0]), float(finite[-1])
            duration = end - start
        if finite.size >= 2:
            step = float(np.median(np.diff(finite)))
            rate = 1.0 / step if step > 0 else None
        gaps = int(gap_rows(time).size)
    ranges = {}
    for col, values in info.columns.items():
        v = values[np.isfinite(values)]
        ranges[col] = (float(v.min()), float(v.max())) if v.size else (math.nan, math.nan)
    return StreamSummary(
        name=info.name,
        file=info.file,
        rows=info.rows,
        start=start,
        end=end,
        duration_s=duration,
        rate_hz=rate,
        gaps=gaps,
        ranges=ranges,
        ok=info.ok,
    )


def _report(loader: SessionLoader) -> InspectReport:
    return InspectReport(
        path=loader.path,
        format=loader.format,
        kind=loader.kind,
        site=loader.site,
        head=loader.head,
        imu_units=loader.imu_config.units if loader.imu_config is not None else None,
        range_sensors=len(loader.range_sensors or ()),
        calibration_file=loader.calibration_file,
        markers=len(loader.markers),
        references={name: _report(sub) for name, sub in loader.references.items()},
        truth=loader.truth_present,
        streams=tuple(_summarise(info) for info in loader.streams.values()),
        findings=tuple(loader.findings),
    )


def inspect_session(path: str | Path) -> InspectReport:
    """Summarise the session at ``path``; never raises for bad input.

    Parameters
    ----------
    path : str or Path
        Session directory.

    Returns
    -------
    InspectReport
        ``report.ok`` is False when there are errors (the CLI then exits with 1).
    """
    loader = SessionLoader(Path(path))
    try:
        loader.run()
    except Exception as exc:  # a bug, not bad input: report it rather than crash
        loader.findings.append(
            Finding(
                "error",
                str(path),
                f"internal error while reading the session ({type(exc).__name__}: {exc}); "
                "please report it",
            )
        )
    return _report(loader)


def _num(x: float | None, fmt: str = ".6g") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


def _config_table(report: InspectReport) -> Table:
    table = Table(title="Configuration", show_header=False, title_justify="left")
    table.add_column("key", style="bold")
    table.add_column("value")
    table.add_row("format", report.format or "-")
    table.add_row("kind", report.kind or "-")
    site = report.site
    if site is not None:
        date = site.date.isoformat() if site.date is not None else "no date"
        table.add_row(
            "site",
            f"lat {math.degrees(site.latitude):.6f} deg, lon {math.degrees(site.longitude):.6f} "
            f"deg, alt {site.altitude_m:g} m, {date}, azimuth {math.degrees(site.azimuth):g} deg",
        )
    else:
        table.add_row("site", "not given")
    head = report.head
    if head is not None:
        overlap = "computed for the null" if head.overlap_m is None else f"{head.overlap_m:g} m"
        table.add_row(
            "head",
            f"{head.kind}, diameter {head.diameter_m:g} m, {head.frequency_hz:g} Hz, TX "
            f"{head.tx_turns} turns {head.tx_side} at {head.tx_current_a:g} A, RX "
            f"{head.rx_turns} turns {head.rx_side}, chord along {head.chord_axis}, gain "
            f"{head.gain:g}, phase {math.degrees(head.phase):g} deg, overlap {overlap}",
        )
    table.add_row("imu units", report.imu_units or "-")
    table.add_row("range sensors", str(report.range_sensors))
    table.add_row("calibration", report.calibration_file or "none")
    table.add_row("markers", str(report.markers))
    refs = ", ".join(
        f"{name} ({ref.kind or '?'})" for name, ref in report.references.items()
    )
    table.add_row("references", refs or "none")
    table.add_row("truth", "present (simulated session)" if report.truth else "none")
    return table


def _streams_table(streams: tuple[StreamSummary, ...], title: str) -> Table:
    table = Table(title=title, title_justify="left")
    for name, justify in (
        ("stream", "left"), ("file", "left"), ("rows", "right"), ("start s", "right"),
        ("end s", "right"), ("duration s", "right"), ("rate Hz", "right"), ("gaps", "right"),
    ):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for s in streams:
        table.add_row(
            Text(s.name, style="" if s.ok else "red"),
            Text(s.file),
            str(s.rows),
            _num(s.start),
            _num(s.end),
            _num(s.duration_s),
            _num(s.rate_hz, ".5g"),
            Text(str(s.gaps), style="yellow" if s.gaps else ""),
        )
    return table


def _ranges_table(streams: tuple[StreamSummary, ...], imu_units: str | None) -> Table:
    table = Table(title="Value ranges", title_justify="left")
    table.add_column("stream")
    table.add_column("column")
    table.add_column("unit")
    table.add_column("min", justify="right")
    table.add_column("max", justify="right")
    for s in streams:
        for col, (lo, hi) in s.ranges.items():
            unit = UNITS.get(col, _EXTRA_UNITS.get(col, "m" if col.startswith("range_") else ""))
            if col.startswith(("re_", "im_")):
                unit = "V"
            if imu_units == "counts" and s.name == "imu" and col not in (TIME, "temperature"):
                unit = "counts"
            table.add_row(s.name, col, unit, _num(lo), _num(hi))
    return table


def render_inspect(report: InspectReport, console: Console) -> None:
    """Print ``report``: configuration, streams, value ranges, then the findings.

    Errors are printed in red, warnings in yellow, each with its file, column and row.

    Parameters
    ----------
    report : InspectReport
    console : rich.console.Console
    """
    console.print(Text(f"Session {report.path}", style="bold"))
    console.print(_config_table(report))
    if report.streams:
        console.print(_streams_table(report.streams, "Streams"))
        console.print(_ranges_table(report.streams, report.imu_units))
    for name, ref in report.references.items():
        if ref.streams:
            console.print(_streams_table(ref.streams, f"Reference pass {name!r}"))
    errors, warnings = report.errors, report.warnings
    if not report.findings:
        console.print(Text("No problems found.", style="green"))
        return
    console.print(
        Text(
            f"{len(errors)} error(s), {len(warnings)} warning(s)",
            style="bold red" if errors else "bold yellow",
        )
    )
    for f in (*errors, *warnings):
        console.print(Text(str(f), style="red" if f.severity == "error" else "yellow"))
