"""The ``sweepmap`` command line: simulate, inspect, import, process."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from sweepmap import __version__

app = typer.Typer(
    name="sweepmap",
    help="A handheld mine detector as a mapping instrument: simulate, inspect, import, process.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()
err = Console(stderr=True)


def _fail(message: str, code: int = 2) -> typer.Exit:
    # the message is text, not markup: "[imaging]" in a config error must stay visible
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
    return typer.Exit(code)


@contextmanager
def _progress(title: str) -> Iterator[callable]:  # type: ignore[valid-type]
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.fields[step]}"),
        TimeElapsedColumn(),
        console=err,
        transient=True,
    ) as bar:
        task = bar.add_task(title, total=1.0, step="")

        def update(step: str, fraction: float) -> None:
            bar.update(task, completed=fraction, step=step)

        yield update


def _version(value: bool) -> None:
    if value:
        console.print(f"sweepmap {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """sweepmap command line."""


@app.command()
def simulate(
    scenario: Annotated[
        str,
        typer.Argument(
            help="Scenario TOML file or preset name (pinpoint, area-scan, calibration, lab-stand)."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Session directory to write.")],
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    duration: Annotated[Optional[float], typer.Option(help="Override duration_s [s].")] = None,  # noqa: UP045
    targets: Annotated[
        int | None, typer.Option(help="Override the number of random targets.")
    ] = None,
    table_format: Annotated[str, typer.Option("--format", help="parquet or csv.")] = "parquet",
    overwrite: Annotated[bool, typer.Option(help="Replace an existing session directory.")] = False,
) -> None:
    """Simulate a session (with truth/) from a scenario."""
    from sweepmap.io.session import SessionError
    from sweepmap.sim.scenario import ScenarioError, load_scenario
    from sweepmap.sim.simulate import simulate_to

    if table_format not in ("parquet", "csv"):
        raise _fail(f"--format must be parquet or csv, not {table_format!r}")
    overrides: dict[str, object] = {}
    if duration is not None:
        if duration <= 0:
            raise _fail("--duration must be positive")
        overrides["duration_s"] = duration
    if targets is not None:
        overrides["count_targets"] = targets
    try:
        sc = load_scenario(scenario, seed=seed, **overrides)
        if out.exists() and any(out.iterdir()) and not overwrite:
            raise _fail(f"{out} exists and is not empty; use --overwrite to replace it")
        with _progress(f"simulating {sc.name}") as update:
            session = simulate_to(
                sc, out, table_format=table_format, overwrite=overwrite, progress=update
            )
    except (ScenarioError, SessionError, FileExistsError) as exc:
        raise _fail(str(exc)) from None
    n_det = 0 if session.detector is None else len(session.detector.time)
    console.print(
        f"wrote [bold]{out}[/]: {sc.kind} '{sc.name}', {sc.duration_s:g} s, "
        f"{len(session.imu.time)} IMU samples, {n_det} detector samples, "
        f"{len(session.markers)} markers, "
        f"{len(session.truth.targets) if session.truth else 0} targets, "
        f"{len(session.references)} reference passes"
    )


@app.command()
def inspect(session: Annotated[Path, typer.Argument(help="Session directory.")]) -> None:
    """Summarise a session (durations, rates, gaps, value ranges) and list its findings."""
    from sweepmap.io.inspect import inspect_session, render_inspect

    report = inspect_session(session)
    render_inspect(report, console)
    if any(f.severity == "error" for f in report.findings):
        raise typer.Exit(1)


@app.command("import")
def import_(
    files: Annotated[list[Path], typer.Argument(help="Plain CSV or whitespace tables.")],
    columns: Annotated[
        list[str],
        typer.Option(
            "--columns",
            "-c",
            help="Comma-separated column names of each file, in file order (repeat once per "
            "file); 'skip' drops a column.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Session directory to write.")],
    units: Annotated[str, typer.Option(help="si or counts.")] = "si",
    kind: Annotated[str, typer.Option(help="calibration, survey or lab-stand.")] = "calibration",
    rate: Annotated[
        float | None, typer.Option(help="Sample rate [Hz] for files without a time column.")
    ] = None,
    time_scale: Annotated[
        float, typer.Option(help="Factor to seconds for time columns (1e-3 for ms).")
    ] = 1.0,
    delimiter: Annotated[
        str | None, typer.Option(help="Field separator (auto when absent).")
    ] = None,
    skip_rows: Annotated[int, typer.Option(help="Lines to skip at the top of every file.")] = 0,
) -> None:
    """Turn plain tables (e.g. raw IMU counts) into a session."""
    from sweepmap.io.importer import ImportError_, ImportNotice, import_tables

    if len(columns) == 1 and len(files) > 1:
        columns = columns * len(files)
    if len(columns) != len(files):
        raise _fail(f"{len(files)} files but {len(columns)} --columns lists: give one per file")
    with warnings.catch_warnings(record=True) as notes:
        warnings.simplefilter("always", ImportNotice)
        try:
            path = import_tables(
                files,
                [c.split(",") for c in columns],
                units,
                out,
                kind=kind,
                rate_hz=rate,
                time_scale=time_scale,
                delimiter=delimiter,
                skip_rows=skip_rows,
            )
        except (ImportError_, FileExistsError, OSError) as exc:
            raise _fail(str(exc)) from None
    for note in notes:
        err.print(f"[yellow]note:[/] {note.message}", highlight=False)
    console.print(f"wrote [bold]{path}[/]; check it with: sweepmap inspect {path}")


@app.command()
def calibrate(
    session: Annotated[Path, typer.Argument(help="A multi-position calibration session.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Calibration file (TOML) to write.")],
    gravity: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(help="Reference gravity [m/s^2] (default: normal gravity at the site)."),
    ] = None,
    field: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option("--field-ut", help="Reference |B| [uT] (default: IGRF at the site and date)."),
    ] = None,
    method: Annotated[str, typer.Option(help="lm or thin-shell.")] = "lm",
    initial_static: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option("--initial-static", help="Length of the static start [s] (default: found)."),
    ] = None,
    sensor: Annotated[Optional[str], typer.Option(help="Sensor identity to record.")] = None,  # noqa: UP045
    noise_from: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            "--noise-from",
            help="The IMU's noise figures: a long static session (two hours resolve the in-run "
            "bias drift) or an earlier calibration file's [noise] (default: the session's "
            "static start, whose drift figure is only a bound).",
        ),
    ] = None,
    plot: Annotated[bool, typer.Option(help="Write the before/after plot beside the file.")] = True,
) -> None:
    """Calibrate accelerometer, gyroscope and magnetometer without a reference platform."""
    from rich.table import Table

    from sweepmap.calibration.file import write_calibration
    from sweepmap.calibration.run import calibrate_session
    from sweepmap.conventions import STANDARD_GRAVITY
    from sweepmap.io.session import SessionError, read_session

    if method not in ("lm", "thin-shell"):
        raise _fail(f"--method must be lm or thin-shell, not {method!r}")
    try:
        data = read_session(session)
    except SessionError as exc:
        raise _fail(f"{session} cannot be read:\n{exc}") from None
    noise = None
    noise_static = None
    if noise_from is not None:
        from sweepmap.calibration.file import CalibrationFileError, read_calibration

        try:
            if noise_from.is_dir():
                noise_static = read_session(noise_from)
            else:
                noise = read_calibration(noise_from).noise
                if noise is None:
                    raise _fail(f"--noise-from {noise_from}: the file has no [noise] table")
        except (SessionError, CalibrationFileError) as exc:
            raise _fail(f"--noise-from {noise_from} cannot be read:\n{exc}") from None
    try:
        with _progress("calibrating") as update:
            run = calibrate_session(
                data,
                gravity=gravity,
                method=method,
                field_ut=field,
                initial_static_s=initial_static,
                sensor=sensor,
                noise=noise,
                noise_static=noise_static,
                progress=update,
            )
    except ValueError as exc:
        raise _fail(f"{session}: {exc}") from None
    cal = run.calibration
    write_calibration(cal, out)
    table = Table(title=f"calibration of {session} ({len(run.intervals.mean)} static intervals)")
    for col in (
        "triad",
        "method",
        "RMSE before",
        "RMSE after",
        "scale",
        "misalignment deg",
        "bias",
    ):
        table.add_column(col)
    for name, unit, triad in (
        ("accelerometer", "m/s^2", cal.accelerometer),
        ("gyroscope", "deg", cal.gyroscope),
        ("magnetometer", "uT", cal.magnetometer),
    ):
        if triad is None:
            continue
        table.add_row(
            name,
            triad.method,
            f"{triad.rmse_before:.4g} {unit}",
            f"{triad.rmse_after:.4g} {unit}",
            " ".join(f"{v:.6g}" for v in triad.scale),
            " ".join(f"{math.degrees(v):.3f}" for v in triad.misalignment),
            " ".join(f"{v:.5g}" for v in triad.bias),
        )
    console.print(table)
    if cal.noise is not None:
        n = cal.noise
        console.print(
            "noise (Allan): accelerometer "
            + " ".join(f"{v:.3g}" for v in n.acc_noise_density)
            + " m/s^2/sqrt(Hz), gyroscope "
            + " ".join(f"{v:.3g}" for v in n.gyro_noise_density)
            + " rad/s/sqrt(Hz)"
        )
        drift, tau = n.acc_bias_drift_sd, n.acc_bias_drift_tau_s
        if all(math.isfinite(float(v)) for v in drift):
            over = (
                " over " + " ".join(f"{v:.0f}" for v in tau) + " s"
                if all(math.isfinite(float(v)) for v in tau)
                else " (correlation time not resolved: give --noise-from a two-hour static)"
            )
            console.print(
                "in-run accelerometer bias drift: "
                + " ".join(f"{v / (1e-3 * STANDARD_GRAVITY):.3g}" for v in drift)
                + " mg"
                + over
            )
    if run.alignment is not None:
        a = run.alignment
        console.print(
            f"initial alignment: yaw {math.degrees(a.yaw):.2f}, pitch {math.degrees(a.pitch):.2f}, "
            f"roll {math.degrees(a.roll):.2f} deg"
        )
    for note in run.warnings:
        err.print(f"[yellow]warning:[/] {note}", highlight=False)
    if plot:
        from sweepmap.calibration.plot import plot_calibration

        png = plot_calibration(run, out.with_suffix(".png"))
        console.print(f"plot: {png}")
    console.print(f"wrote [bold]{out}[/]")


@app.command()
def process(
    session: Annotated[Optional[Path], typer.Argument(help="Session directory.")] = None,  # noqa: UP045
    out: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--out", "-o", help="Output directory."),
    ] = None,
    calibration: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            help="Calibration file from 'sweepmap calibrate' (default: the session's "
            "[calibration] file, if any)."
        ),
    ] = None,
    config: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="Configuration TOML (docs/configuration.md; default: every default)."),
    ] = None,
    print_config: Annotated[
        bool, typer.Option("--print-config", help="Print every key with its default and exit.")
    ] = False,
    from_stage: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(
            "--from",
            help="Rerun from this stage (imaging, targets or report) on the previous run in "
            "--out: the navigation comes from its checkpoint.",
        ),
    ] = None,
) -> None:
    """Run every available processing stage and write the outputs of docs/outputs.md."""
    from sweepmap.io.session import SessionError
    from sweepmap.pipeline import RerunError
    from sweepmap.pipeline import process as run
    from sweepmap.pipeline_config import ConfigError, default_config_toml, load_process_config

    if print_config:
        print(default_config_toml(), end="")
        return
    if session is None or out is None:
        raise _fail("give a SESSION and --out DIR (or --print-config)")
    try:
        cfg = load_process_config(config) if config is not None else None
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    try:
        with _progress("processing") as update:
            result = run(
                session,
                out,
                progress=update,
                calibration=calibration,
                config=cfg,
                from_stage=from_stage,
            )
    except SessionError as exc:
        raise _fail(f"{session} cannot be processed:\n{exc}") from None
    except RerunError as exc:
        raise _fail(str(exc)) from None
    if config is not None:
        (out / "config.toml").write_text(config.read_text())
    for stage, status in result.stages.items():
        colour = (
            "green"
            if status.startswith("done")
            else "red"
            if status.startswith("failed")
            else "yellow"
        )
        console.print(f"  {stage:<12} [{colour}]{escape(status)}[/]")
    if result.accuracy:
        a = result.accuracy
        console.print(
            "against the simulator's truth: coil-centre horizontal RMSE "
            f"{_mm(a.get('horizontal_rmse_m'))} (95th percentile "
            f"{_mm(a.get('horizontal_p95_m'))}), vertical RMSE {_mm(a.get('vertical_rmse_m'))}"
        )
    truth = result.details.get("targets", {})
    score = truth.get("against_truth") if isinstance(truth, dict) else None
    if score:
        console.print(
            f"targets against truth (5 cm halo): {score['n_detected']} of {score['n_truth']} "
            f"found, {score['n_false']} false; pinpoint RMSE "
            f"{_mm(score.get('pinpoint_rmse_m'))}, depth RMSE {_mm(score.get('depth_rmse_m'))}"
        )
    if (out / "report.html").is_file():
        console.print(f"report: {out / 'report.html'}")
    n_warn = sum(f.severity == "warning" for f in result.findings)
    n_files = len(result.outputs) + 1
    console.print(
        f"wrote {out} ({n_files} files, listed in run.json); {n_warn} warnings, "
        f"{result.seconds:.1f} s"
    )
    if result.failed:
        raise typer.Exit(1)


def _mm(value: object) -> str:
    """A length in m as mm for the summary; "n/a" when missing (None after a JSON round
    trip of NaN) or not finite."""
    import math

    if not isinstance(value, int | float) or not math.isfinite(value):
        return "n/a"
    return f"{value * 1e3:.1f} mm"


markers_app = typer.Typer(help="Complex magnetic markers.", no_args_is_help=True)
app.add_typer(markers_app, name="markers")


@app.command()
def coach(
    results: Annotated[
        Path, typer.Argument(help="Output directory of 'sweepmap process' (its trajectory.csv).")
    ],
    session: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="The session, to adapt the targets to its head and detector rate."),
    ] = None,
) -> None:
    """Operator coaching: sweep height, speed, tilt and coverage, a score and advice."""
    from sweepmap.io.session import SessionError, read_session
    from sweepmap.report import write_coaching

    if not (results / "trajectory.csv").is_file():
        raise _fail(f"{results} has no trajectory.csv: run 'sweepmap process' first")
    sess = None
    if session is not None:
        try:
            sess = read_session(session)
        except SessionError as exc:
            raise _fail(f"{session} cannot be read:\n{exc}") from None
    write_coaching(results, sess)
    console.print((results / "coaching.txt").read_text())


@markers_app.command("design")
def markers_design(
    count: Annotated[int, typer.Option(help="Number of markers to propose.")] = 2,
    discs: Annotated[str, typer.Option(help="Disc counts, comma separated.")] = "2,3,4",
    pitch: Annotated[str, typer.Option(help="Pitches [m], comma separated, >= 0.05.")] = "0.05",
    min_separation: Annotated[float, typer.Option(help="Guaranteed distance (0-2).")] = 0.1,
) -> None:
    """Rank marker codes by distinguishability and propose a set."""
    from sweepmap.markers.design import design_markers

    try:
        design = design_markers(
            count,
            disc_counts=[int(k) for k in discs.split(",")],
            pitches_m=[float(p) for p in pitch.split(",")],
            min_separation=min_separation,
        )
    except ValueError as exc:
        raise _fail(str(exc)) from None
    for c in design.ranking:
        flag = " palindrome: no direction" if c.palindrome else ""
        console.print(
            f"{c.code:<14} {c.pitch_m:.3f} m  nearest {c.nearest:<16} {c.nearest_distance:.3f}"
            f"  direction {c.direction_distance:.3f}{flag}"
        )
    codes = ", ".join(f"{m.id}={m.code}@{m.pitch_m:g}" for m in design.proposal)
    console.print(f"proposal: {codes} (min separation {design.min_separation:.3f})")


# --- live mode (issue 9): live, recover, replay; the logic is in sweepmap.live ---------------
@app.command()
def live(
    source: Annotated[
        str,
        typer.Option(
            help="udp://127.0.0.1:PORT (binds to 127.0.0.1 unless a host is given), "
            "serial:///dev/ttyX, or replay:SESSION."
        ),
    ],
    record: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="Append-only crash-safe log of everything received (docs/live.md)."),
    ] = None,
    calibration: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="Calibration file from 'sweepmap calibrate', applied to each sample."),
    ] = None,
    duration: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(help="Stop after this many seconds (default: the source's end or Ctrl-C)."),
    ] = None,
    speed: Annotated[float, typer.Option(help="Time factor of a replay: source.")] = 1.0,
    no_markers: Annotated[
        bool, typer.Option("--no-markers", help="Do not run the online marker detection.")
    ] = False,
) -> None:
    """Ingest live frames, navigate and detect markers online, show position, fixes and alarms."""
    from sweepmap.calibration.file import CalibrationFileError, read_calibration
    from sweepmap.live.recorder import RecorderError
    from sweepmap.live.run import run_live
    from sweepmap.live.sources import SourceError

    cal = None
    if calibration is not None:
        try:
            cal = read_calibration(calibration)
        except CalibrationFileError as exc:
            raise _fail(str(exc)) from None
    try:
        summary = run_live(
            source, record=record, calibration=cal, duration_s=duration, speed=speed,
            markers_online=not no_markers,
        )  # fmt: skip
    except (SourceError, RecorderError) as exc:
        raise _fail(str(exc)) from None
    d = summary.decoder
    print(
        f"stopped ({summary.stopped_by}) after {summary.seconds:.1f} s: {d.frames} frames, "
        f"{summary.imu_samples} imu samples, {d.malformed} malformed, {d.out_of_order} out of "
        f"order, {d.dropped} dropped",
        flush=True,
    )


@app.command()
def recover(
    log: Annotated[Path, typer.Argument(help="A log written by 'sweepmap live --record'.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Session directory to write.")],
    overwrite: Annotated[bool, typer.Option(help="Write into a non-empty directory.")] = False,
) -> None:
    """Write every complete record of a live log as a session; say what was lost."""
    from sweepmap.live.recorder import RecorderError
    from sweepmap.live.recorder import recover as run_recover

    try:
        report = run_recover(log, out, overwrite=overwrite)
    except RecorderError as exc:
        raise _fail(str(exc)) from None
    for line in report.lines():
        print(line)
    print(f"wrote {out}")


@app.command()
def replay(
    session: Annotated[Path, typer.Argument(help="Session directory.")],
    to: Annotated[
        str, typer.Option("--to", help="udp://127.0.0.1:PORT or serial:///dev/ttyX (a pty works).")
    ],
    speed: Annotated[float, typer.Option(help="Time factor (10 = ten times real time).")] = 1.0,
    duration: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(help="Send only the first this many seconds of the session."),
    ] = None,
) -> None:
    """Send a session as live frames at real speed (or --speed times faster)."""
    from sweepmap.io.session import SessionError
    from sweepmap.live.replay import replay as run_replay

    try:
        stats = run_replay(session, to, speed=speed, duration_s=duration)
    except SessionError as exc:
        raise _fail(f"{session} cannot be replayed:\n{exc}") from None
    except ValueError as exc:
        raise _fail(str(exc)) from None
    counts = ", ".join(f"{k} {v}" for k, v in stats.frames.items())
    late = stats.max_late_s * 1e3
    print(f"sent {counts} frames in {stats.seconds:.2f} s (max late {late:.1f} ms)")


@app.command()
def batch(
    sessions: Annotated[
        Optional[list[Path]],  # noqa: UP045
        typer.Argument(help="Session directories, or directories holding sessions."),
    ] = None,
    out: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--out", "-o", help="Campaign output directory (one folder per session)."),
    ] = None,
    scheduler: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Dask scheduler address (default: a LocalCluster on this machine)."),
    ] = None,
    workers: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Worker processes of the LocalCluster (default: the CPU count)."),
    ] = None,
    calibration: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="Calibration file for every session (default: each session's own)."),
    ] = None,
    config: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="Configuration TOML (docs/configuration.md)."),
    ] = None,
    timeout: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(help="Per-session time limit in seconds; its worker is restarted."),
    ] = None,
    catalogue_only: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            "--catalogue-only", help="Only rebuild the catalogue of this campaign output directory."
        ),
    ] = None,
) -> None:
    """Process many sessions on Dask and write the campaign catalogue (docs/batch.md);
    exits 1 when a session is not done."""
    from sweepmap.batch import BatchError, run_cli

    try:
        code = run_cli(
            sessions or [],
            out,
            scheduler=scheduler,
            workers=workers,
            calibration=calibration,
            config=config,
            timeout_s=timeout,
            catalogue_only=catalogue_only,
            console=console,
            err=err,
        )
    except BatchError as exc:
        raise _fail(str(exc)) from None
    if code:
        raise typer.Exit(code)


# --- multi-tone spectra (issue 7): spectra, spectra-simulate; logic in sweepmap.multitone ----
@app.command()
def spectra(
    recording: Annotated[
        Path, typer.Argument(help="Multi-tone TX+RX recording (.parquet, docs/multitone.md).")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Directory for the CSVs and plot.")],
    air: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="Air-reference recording (default: the one the recording names)."),
    ] = None,
    classify: Annotated[
        bool, typer.Option(help="Classify among the thesis' spheres when applicable.")
    ] = True,
) -> None:
    """Amplitude and phase spectra of a multi-tone recording (CSV and plot) and a summary."""
    from sweepmap.multitone.recording import RecordingError
    from sweepmap.multitone.spectra import write_spectra

    try:
        report = write_spectra(recording, out, air=air, classify=classify)
    except RecordingError as exc:
        raise _fail(str(exc)) from None
    for note in report.warnings:
        err.print(f"[yellow]warning:[/] {escape(note)}", highlight=False)
    for line in report.summary:
        print(line)
    print(f"wrote {', '.join(str(p) for p in report.outputs)}")


@app.command("spectra-simulate")
def spectra_simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Recording to write (.parquet).")],
    obj: Annotated[
        str, typer.Option("--object", help="air or MATERIAL:<diameter>mm, e.g. bronze:20mm.")
    ] = "air",
    distance_mm: Annotated[
        float, typer.Option(help="Distance below the head on its most sensitive axis [mm].")
    ] = 100.0,
    lateral_mm: Annotated[
        str, typer.Option(help="Offset from that axis along body x,y [mm], e.g. 2,-1.")
    ] = "0,0",
    duration: Annotated[float, typer.Option(help="Record length [s].")] = 0.1,
    waveform: Annotated[
        str, typer.Option(help="sinc (thesis eq. (1)) or sine (8.17 kHz).")
    ] = "sinc",
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Simulate a multi-tone recording of a sphere (and its air reference beside it)."""
    from sweepmap.multitone.recording import RecordingError
    from sweepmap.multitone.spectra import simulate_to_file

    try:
        lat = tuple(float(v) * 1e-3 for v in lateral_mm.split(","))
    except ValueError:
        raise _fail(f"--lateral-mm {lateral_mm!r} is not two numbers x,y") from None
    if len(lat) != 2:
        raise _fail(f"--lateral-mm {lateral_mm!r} is not two numbers x,y")
    try:
        rec, air_path = simulate_to_file(
            out, obj, distance_mm * 1e-3, (lat[0], lat[1]), duration, waveform, seed
        )
    except (ValueError, RecordingError) as exc:
        raise _fail(str(exc)) from None
    print(f"wrote {rec}" + (f" and its air reference {air_path}" if air_path else ""))


# --- ROS 2 bags (issue 8): import-bag; logic in sweepmap.io.rosbag ----------------------------
@app.command("import-bag")
def import_bag_cmd(
    bag: Annotated[
        Path, typer.Argument(help="ROS 2 bag: its folder (metadata.yaml), a .db3 or a .mcap.")
    ],
    out: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--out", "-o", help="Session directory to write (not needed with --list)."),
    ] = None,
    imu_topic: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="sensor_msgs/msg/Imu topic (default: the only one)."),
    ] = None,
    mag_topic: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="sensor_msgs/msg/MagneticField topic (default: the only one, if any)."),
    ] = None,
    range_topic: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(
            "--range-topic",
            help="sensor_msgs/msg/Range topic, repeated in the order of [[range_sensor]].",
        ),
    ] = None,
    detector_topic: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Vector3Stamped or Float64MultiArray detector topic (import-ros.md)."),
    ] = None,
    config: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="TOML with [head], [site], [imu], [[range_sensor]] and [ros]."),
    ] = None,
    list_: Annotated[
        bool, typer.Option("--list", help="Print the bag's topics and their types, and exit.")
    ] = False,
    overwrite: Annotated[bool, typer.Option(help="Write into a non-empty directory.")] = False,
) -> None:
    """Import a ROS 2 bag (sqlite3 or MCAP) as a session (docs/import-ros.md)."""
    # rosbags itself is imported only when a bag is read: a missing install is an ImportError
    from sweepmap.io.rosbag import BagError, RosbagNotice, format_topics, import_bag, list_topics

    try:
        if list_:
            print(format_topics(list_topics(bag)))
            return
        if out is None:
            raise _fail("give --out SESSION (or --list to see the topics)")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RosbagNotice)  # printed from the report below
            with _progress("importing") as update:
                report = import_bag(
                    bag,
                    out,
                    imu_topic=imu_topic,
                    mag_topic=mag_topic,
                    range_topics=tuple(range_topic or ()),
                    detector_topic=detector_topic,
                    config=config,
                    overwrite=overwrite,
                    progress=update,
                )
    except (BagError, FileExistsError, ImportError, OSError) as exc:
        raise _fail(str(exc)) from None
    for line in report.summary_lines():
        print(line)
    for note in report.warnings:
        err.print(f"[yellow]note:[/] {escape(note)}", highlight=False)
    for finding in report.findings:
        err.print(f"[yellow]note:[/] imported session: {escape(str(finding))}", highlight=False)
    where = report.session
    console.print(f"wrote [bold]{where}[/]; check it with: sweepmap inspect {where}")


# --- web viewer (issue 8): serve; logic in sweepmap.viewer ------------------------------------
@app.command()
def serve(
    results: Annotated[Path, typer.Argument(help="Output directory of 'sweepmap process'.")],
    port: Annotated[int, typer.Option(help="TCP port (0: any free port).")] = 8765,
    host: Annotated[
        str, typer.Option(help="Address to listen on (127.0.0.1: this machine only).")
    ] = "127.0.0.1",
    open_browser: Annotated[
        bool, typer.Option("--open/--no-open", help="Open the page in the default browser.")
    ] = False,
    quiet: Annotated[bool, typer.Option(help="Do not log the requests.")] = False,
) -> None:
    """Serve a local web viewer of a results directory: maps, trajectory, targets and each
    target's fit (docs/viewer.md); Ctrl+C stops it."""
    from sweepmap.viewer import ResultsError, make_server
    from sweepmap.viewer import serve as serve_viewer

    if not 0 <= port <= 65535:
        raise _fail(f"--port {port} is not a TCP port (0-65535)")
    try:
        server = make_server(results, host=host, port=port, quiet=quiet)
    except ResultsError as exc:
        raise _fail(str(exc)) from None
    except OSError as exc:
        raise _fail(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    if not server.check_host:
        err.print(
            f"[yellow]note:[/] listening on {escape(host)}: other machines can reach the viewer",
            highlight=False,
        )
    console.print(f"serving [bold]{escape(str(results))}[/] at {server.url} (Ctrl+C to stop)")
    serve_viewer(server, open_browser=open_browser)


def reference_markdown() -> str:
    """The CLI reference (docs/cli.md), generated from the commands themselves: each
    command's help text and its arguments and options with their help and defaults."""
    root = typer.main.get_command(app)
    lines = [
        "# Command-line reference",
        "",
        "Generated from the commands by `sweepmap.cli.reference_markdown()`; "
        "`tests/test_cli.py` fails when this page and the commands disagree.",
        "",
    ]

    # typer carries its own copy of click: duck typing rather than isinstance
    def walk(cmd: Any, path: list[str]) -> None:
        commands = getattr(cmd, "commands", None)
        if commands:
            for name in sorted(commands):
                walk(commands[name], [*path, name])
            return
        usage = " ".join(["sweepmap", *path])
        params = [p for p in cmd.params if p.name != "help"]
        is_arg = [getattr(p, "param_type_name", "") == "argument" for p in params]
        args = " ".join((p.name or "").upper() for p, a in zip(params, is_arg, strict=True) if a)
        lines.extend([f"## `{usage}`", "", f"    {usage} {args} [OPTIONS]".rstrip(), ""])
        lines.extend([(cmd.help or "").strip(), ""])
        if params:
            lines.extend(["| argument / option | help | default |", "|---|---|---|"])
            for p, a in zip(params, is_arg, strict=True):
                flag = f"`{(p.name or '').upper()}`" if a else ", ".join(f"`{o}`" for o in p.opts)
                text = str(getattr(p, "help", "") or "")
                default = p.default if p.default not in (None, (), False) else ""
                text = " ".join(text.split()).replace("|", "\\|")
                lines.append(f"| {flag} | {text} | {default} |")
            lines.append("")

    walk(root, [])
    return "\n".join(lines).rstrip() + "\n"


def main() -> None:
    """Entry point of the ``sweepmap`` script."""
    app()


if __name__ == "__main__":
    main()
