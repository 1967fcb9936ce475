"""Golden replays: fixed simulated sessions whose processed outputs are committed (issue 10).

Each scenario of ``tests/golden/scenarios/*.toml`` is simulated with its own fixed seed and
processed exactly as a user would (``sweepmap process`` for a survey, ``sweepmap calibrate``
for a calibration session) in a temporary directory; a compact digest of what came out is
compared with the committed copy in ``tests/golden/expected/<name>/`` by
``tests/test_golden.py``. Any change of behaviour then shows as a failing test and, once it
is wanted, as a reviewed diff of the committed files: the idea of PX4 ECL/EKF2's change
indicator (a committed CSV of the filter's outputs on a fixed log). See docs/golden.md.

The digest (one :class:`Table` per CSV file):

``trajectory``
    trajectory.csv decimated to 1 Hz: time, easting, northing, upward and the three sds.
``marker_fixes``
    every row and column of marker_fixes.csv.
``targets``
    every row and column of targets.csv (the dig list).
``calibration``
    the calibration file's parameters, flattened to ``key, number, text`` rows (its
    ``created`` date and ``source`` path left out).
``run``
    run.json's stage statuses, accuracy against truth, per-stage details, notes and findings
    for a survey; the static intervals, initial alignment and warnings of a calibration run.
    Flattened like ``calibration``; timings, dates, paths and versions are left out.

Regenerate on purpose (then review ``git diff tests/golden/expected`` and commit it)::

    make golden                                    # = python tests/golden/replay.py --update
    python tests/golden/replay.py --update pinpoint   # one scenario
    python tests/golden/replay.py --check          # compare without writing (as the test)
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

HERE = Path(__file__).resolve().parent
SCENARIOS = HERE / "scenarios"
EXPECTED = HERE / "expected"

#: Relative tolerance of every number. Replays are bit-for-bit equal between runs, thread
#: counts (NUMBA/OMP/OpenBLAS 1 vs 2) and hash seeds (measured: docs/golden.md), so this only
#: leaves room for last-bit differences of another BLAS or CPU; it is below what any change of
#: the code makes (a kernel's last bits alone move dig positions by ~1e-5 of their scale).
RTOL = 1e-6
#: Absolute tolerance, as a fraction of the largest magnitude of the column (a table of rows)
#: or of the quantity itself (a key-value table, where every row has its own unit): 1e-7 m
#: for a trajectory within a metre of the origin, 1e-13 m^3 for polarisabilities of 1e-6 m^3.
ATOL = 1e-7
#: Rows of trajectory.csv kept: the first sample of every whole period from its start [s].
TRAJECTORY_STEP_S = 1.0
#: Trajectory columns kept (docs/outputs.md).
TRAJECTORY_COLUMNS = (
    "time",
    "easting",
    "northing",
    "upward",
    "sd_easting",
    "sd_northing",
    "sd_upward",
)
#: Columns holding text (compared exactly); every other column holds numbers.
TEXT_COLUMNS = frozenset({"marker_id", "target_id", "material", "category", "label", "key", "text"})
#: Key-value tables: one quantity per row, compared row by row (``key`` names it).
RECORD_TABLES = frozenset({"calibration", "run"})
#: run.json keys left out of the digest: machine, path and time dependent, or lists of files.
RUN_EXCLUDED = ("sweepmap", "session", "outputs", "seconds")
#: Calibration-file keys left out: when and from where it was made.
CALIBRATION_EXCLUDED = ("created", "source")
#: Differing rows listed per table in a failure message.
MAX_LISTED = 5
REGENERATE = (
    "If the change is intended, regenerate the golden files with `make golden` "
    "(python tests/golden/replay.py --update), review `git diff tests/golden/expected` and "
    "commit them on purpose together with the change. If it is not, and no code changed, "
    "rule out a stale numba cache (a kernel whose callee in another file changed): "
    "python tests/golden/replay.py --check --fresh-cache"
)
#: How long one replay may take (a cold numba cache compiles every kernel) [s].
CHILD_TIMEOUT_S = 900.0
#: Replays of a scenario at most until one loads every kernel from numba's cache.
ATTEMPTS = 1
#: The child's list of the cached kernels it had to compile (not a digest table).
COMPILED_FILE = "compiled.json"
#: Replays the last :func:`golden_outputs` of each scenario needed (2 or 3: the cache was cold).
ATTEMPTS_MADE: dict[str, int] = {}
#: Placeholder for the temporary directory in text (paths would differ on every run).
TMP = "<tmp>"


class GoldenError(ValueError):
    """A golden scenario or committed file that cannot be used; the message says which."""


@dataclass(frozen=True)
class Table:
    """A digest table: named columns of equal length, in order.

    Attributes
    ----------
    columns : dict of str -> (N,) array
        float64 for numbers (NaN for an empty cell), str for the :data:`TEXT_COLUMNS`.
    """

    columns: dict[str, NDArray[np.float64] | NDArray[np.str_]]

    def __post_init__(self) -> None:
        lengths = {name: len(v) for name, v in self.columns.items()}
        if len(set(lengths.values())) > 1:
            raise GoldenError(f"columns of unequal length: {lengths}")

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def names(self) -> tuple[str, ...]:
        """Column names in order."""
        return tuple(self.columns)

    @classmethod
    def from_rows(cls, header: Sequence[str], rows: Sequence[Sequence[str]]) -> Table:
        """A table from CSV cells: text columns as read, the others parsed as floats."""
        columns: dict[str, NDArray[np.float64] | NDArray[np.str_]] = {}
        for j, name in enumerate(header):
            cells = [row[j] for row in rows]
            if name in TEXT_COLUMNS:
                columns[name] = np.array(cells, dtype=np.str_)
            else:
                try:
                    columns[name] = np.array(
                        [float(c) if c.strip() else math.nan for c in cells], dtype=np.float64
                    )
                except ValueError as exc:
                    raise GoldenError(f"column {name!r} is not numeric: {exc}") from None
        return cls(columns)

    @classmethod
    def read_csv(cls, path: Path) -> Table:
        """Read a CSV file with one header row (the project's output files, the golden ones)."""
        try:
            with path.open(newline="") as fh:
                header, *rows = list(csv.reader(fh))
        except (OSError, ValueError) as exc:
            raise GoldenError(f"{path}: cannot be read ({exc})") from None
        bad = [k for k, row in enumerate(rows) if len(row) != len(header)]
        if bad:
            raise GoldenError(f"{path}: row {bad[0]} has another number of cells than the header")
        try:
            return cls.from_rows(header, rows)
        except GoldenError as exc:
            raise GoldenError(f"{path}: {exc}") from None

    def write_csv(self, path: Path) -> None:
        """Write as CSV; numbers as the shortest text that reads back to the same float."""
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(self.names)
            for i in range(len(self)):
                w.writerow([_cell(v[i]) for v in self.columns.values()])

    def select(self, rows: NDArray[np.intp], names: Sequence[str] | None = None) -> Table:
        """The rows ``rows`` of the columns ``names`` (all when None)."""
        keep = self.names if names is None else tuple(names)
        missing = [n for n in keep if n not in self.columns]
        if missing:
            raise GoldenError(f"columns {missing} missing; have {list(self.names)}")
        return Table({n: self.columns[n][rows] for n in keep})


def _cell(value: object) -> str:
    if isinstance(value, str | np.str_):
        return str(value)
    v = float(value)  # type: ignore[arg-type]
    return "" if math.isnan(v) else repr(v)


def _text(value: str | bool | None) -> str:
    """TOML/JSON spelling of a non-numeric leaf."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    return value


def records(items: Iterable[tuple[str, object]]) -> Table:
    """A key-value table (``key``, ``number``, ``text``) from flattened ``(key, value)`` pairs.

    Numbers (not booleans) go to ``number`` with ``text`` empty; strings, booleans
    (``true``/``false``) and None (``null``) go to ``text`` with ``number`` NaN.
    """
    keys: list[str] = []
    numbers: list[float] = []
    texts: list[str] = []
    for key, value in items:
        keys.append(key)
        if isinstance(value, bool) or value is None or isinstance(value, str):
            numbers.append(math.nan)
            texts.append(_text(value))
        elif isinstance(value, int | float):
            numbers.append(float(value))
            texts.append("")
        else:
            raise GoldenError(f"{key}: cannot digest a {type(value).__name__}")
    return Table(
        {
            "key": np.array(keys, dtype=np.str_),
            "number": np.array(numbers, dtype=np.float64),
            "text": np.array(texts, dtype=np.str_),
        }
    )


def flatten(value: object, prefix: str = "") -> list[tuple[str, object]]:
    """``(key, leaf)`` pairs of nested dicts and lists: ``a.b[2].c``, dict keys sorted."""
    if isinstance(value, Mapping):
        out: list[tuple[str, object]] = []
        for k in sorted(value, key=str):
            out += flatten(value[k], f"{prefix}.{k}" if prefix else str(k))
        return out
    if isinstance(value, list | tuple):
        out = []
        for i, v in enumerate(value):
            out += flatten(v, f"{prefix}[{i}]")
        return out
    return [(prefix, value)]


def _scrub(value: object, tmp: Path) -> object:
    """Text with the temporary directory replaced by :data:`TMP` (nested values too)."""
    if isinstance(value, str):
        return value.replace(str(tmp), TMP)
    if isinstance(value, Mapping):
        return {k: _scrub(v, tmp) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_scrub(v, tmp) for v in value]
    return value


# --- the replays ----------------------------------------------------------------------------
def scenario_names() -> list[str]:
    """Names of the golden scenarios (``tests/golden/scenarios/<name>.toml``), sorted."""
    return sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def scenario_path(name: str) -> Path:
    """The scenario file of ``name``; GoldenError naming the known ones when there is none."""
    path = SCENARIOS / f"{name}.toml"
    if not path.is_file():
        raise GoldenError(
            f"no golden scenario {name!r} ({path} missing); known: {', '.join(scenario_names())}"
        )
    return path


def decimate(trajectory: Table, step_s: float = TRAJECTORY_STEP_S) -> Table:
    """The first row at or after each whole ``step_s`` from the first time, the kept columns."""
    t = np.asarray(trajectory.columns["time"], dtype=np.float64)
    if len(t) == 0:
        return trajectory.select(np.arange(0, dtype=np.intp), TRAJECTORY_COLUMNS)
    marks = t[0] + step_s * np.arange(math.floor((t[-1] - t[0]) / step_s) + 1)
    rows = np.unique(np.searchsorted(t, marks - 1e-9 * step_s))
    return trajectory.select(rows[rows < len(t)].astype(np.intp), TRAJECTORY_COLUMNS)


def _survey_digest(session_dir: Path, out: Path, tmp: Path) -> dict[str, Table]:
    from sweepmap.pipeline import process

    result = process(session_dir, out)
    if result.failed:
        raise GoldenError(f"processing failed: {result.stages}")
    digest: dict[str, Table] = {}
    digest["trajectory"] = decimate(Table.read_csv(out / "trajectory.csv"))
    for name in ("marker_fixes", "targets"):
        if (out / f"{name}.csv").exists():
            digest[name] = Table.read_csv(out / f"{name}.csv")
    manifest = json.loads((out / "run.json").read_text())
    kept = {k: v for k, v in manifest.items() if k not in RUN_EXCLUDED}
    digest["run"] = records(flatten(_scrub(kept, tmp)))
    return digest


def _calibration_digest(session_dir: Path, out: Path, tmp: Path) -> dict[str, Table]:
    from sweepmap.calibration.file import write_calibration
    from sweepmap.calibration.run import calibrate_session
    from sweepmap.io.session import read_session

    run = calibrate_session(read_session(session_dir))
    path = write_calibration(run.calibration, out / "calibration.toml")
    # the file as a user gets it: what `sweepmap process --calibration` reads back
    document = tomllib.loads(path.read_text())
    kept = {k: v for k, v in document.items() if k not in CALIBRATION_EXCLUDED}
    summary: dict[str, object] = {
        "static_intervals": len(run.intervals.mean),
        "gravity": run.gravity,
        "field_ut": run.field_ut,
        "warnings": list(run.warnings),
    }
    if run.alignment is not None:
        a = run.alignment
        summary["alignment"] = {"yaw": a.yaw, "pitch": a.pitch, "roll": a.roll}
    return {
        "calibration": records(flatten(_scrub(kept, tmp))),
        "run": records(flatten(_scrub(summary, tmp))),
    }


def compute_digest(name: str) -> dict[str, Table]:
    """Simulate golden scenario ``name``, process it and digest the outputs, in this process.

    The result is the committed one only when every numba kernel came from numba's on-disk
    cache (see :func:`golden_outputs`, which checks that).
    """
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate_to

    scenario = load_scenario(scenario_path(name))
    with tempfile.TemporaryDirectory(prefix=f"golden-{name}-") as d:
        tmp = Path(d)
        simulate_to(scenario, tmp / "session")
        out = tmp / "results"
        out.mkdir()
        if scenario.kind == "calibration":
            return _calibration_digest(tmp / "session", out, tmp)
        return _survey_digest(tmp / "session", out, tmp)


def _digest_child(name: str, out: Path) -> None:
    """The child process of :func:`golden_outputs`: the digest as CSV files in ``out`` and
    :data:`COMPILED_FILE`, the cached kernels numba had to compile in this process."""
    from numba.core import event

    class _Compiled(event.Listener):
        def __init__(self) -> None:
            self.names: list[str] = []

        def on_start(self, ev: event.Event) -> None:
            dispatcher = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
            stats = getattr(dispatcher, "stats", None)
            # a kernel without cache=True is compiled by every replay, after the same loads
            if getattr(stats, "cache_path", None) is not None:
                func = getattr(dispatcher, "py_func", None)
                where = getattr(func, "__module__", "?")
                self.names.append(f"{where}.{getattr(func, '__qualname__', dispatcher)}")

        def on_end(self, ev: event.Event) -> None:
            pass

    with event.install_listener("numba:compile", _Compiled()) as compiled:
        digest = compute_digest(name)
    for stem, table in digest.items():
        table.write_csv(out / f"{stem}.csv")
    (out / COMPILED_FILE).write_text(json.dumps(sorted(set(compiled.names)), indent=1) + "\n")


def golden_outputs(
    name: str,
    *,
    cache_dir: Path | None = None,
    attempts: int = ATTEMPTS,
    timeout_s: float = CHILD_TIMEOUT_S,
) -> dict[str, Table]:
    """Simulate golden scenario ``name`` with its fixed seed, process it, digest the outputs.

    The replay runs in a fresh Python process, which records the numba kernels it had to
    compile. sweepmap's kernels use no ``fastmath``, so a kernel compiled in the running
    process and one loaded from numba's cache give the same bits, and one replay is enough
    (``attempts=1``, the default). With ``attempts > 1`` a replay that compiled kernels is
    repeated until one loads everything from the cache: a way to tell a cache effect from a
    change of behaviour when a replay differs (docs/golden.md).

    Parameters
    ----------
    name : str
        A scenario of ``tests/golden/scenarios/`` (:func:`scenario_names`).
    cache_dir : Path, optional
        ``NUMBA_CACHE_DIR`` of the replay (None: numba's default, the ``__pycache__``
        folders beside the sources, shared with every other run). A new empty folder rules
        out stale cache entries (numba does not notice a changed callee in another file).
    attempts : int
        Replays at most, until one compiles nothing (the last is accepted either way).
    timeout_s : float, s
        How long one replay may take.

    Returns
    -------
    dict of str -> Table
        The digest (module docstring), keyed by file stem.

    Raises
    ------
    GoldenError
        Unknown scenario, a pipeline stage failed, or a replay process failed.
    """
    scenario_path(name)  # fail here, not in the child, for an unknown name
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    compiled: list[str] = []
    for attempt in range(1, attempts + 1):
        ATTEMPTS_MADE[name] = attempt
        with tempfile.TemporaryDirectory(prefix=f"golden-{name}-out-") as d:
            out = Path(d)
            command = [sys.executable, str(HERE / "replay.py"), "--digest", name, "--out", d]
            try:
                proc = subprocess.run(
                    command,
                    env=env,
                    capture_output=True,
                    text=True,
                    timeout=timeout_s,
                    check=False,
                )
            except subprocess.TimeoutExpired:
                raise GoldenError(f"replay of {name!r} took more than {timeout_s:g} s") from None
            if proc.returncode != 0:
                tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
                raise GoldenError(f"replay of {name!r} failed (exit {proc.returncode}):\n{tail}")
            compiled = json.loads((out / COMPILED_FILE).read_text())
            if not compiled or attempt == attempts:
                return {p.stem: Table.read_csv(p) for p in sorted(out.glob("*.csv"))}
    raise GoldenError(
        f"replay of {name!r} compiled numba kernels in each of {attempts} attempts (can numba "
        f"write its cache? NUMBA_CACHE_DIR={env.get('NUMBA_CACHE_DIR', 'unset')}): "
        + ", ".join(compiled[:8])
    )


def expected_dir(name: str) -> Path:
    """``tests/golden/expected/<name>/``."""
    return EXPECTED / name


def write_expected(name: str, digest: Mapping[str, Table]) -> list[Path]:
    """Replace the committed files of ``name`` with ``digest``; returns the files written."""
    folder = expected_dir(name)
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("*.csv"):
        if old.stem not in digest:
            old.unlink()
    written = []
    for stem, table in sorted(digest.items()):
        table.write_csv(folder / f"{stem}.csv")
        written.append(folder / f"{stem}.csv")
    return written


def read_expected(name: str) -> dict[str, Table]:
    """The committed digest of ``name``; GoldenError when there is none."""
    folder = expected_dir(name)
    files = sorted(folder.glob("*.csv"))
    if not files:
        raise GoldenError(
            f"no committed golden outputs for {name!r} in {folder}: generate them with "
            "`make golden` and commit them"
        )
    return {p.stem: Table.read_csv(p) for p in files}


# --- comparison -----------------------------------------------------------------------------
def _close(
    actual: NDArray[np.float64], expected: NDArray[np.float64], atol: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Element-wise: equal NaN-ness, equal infinities, else within RTOL and ``atol``."""
    a, e = np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64)
    nan_a, nan_e = np.isnan(a), np.isnan(e)
    finite = np.isfinite(a) & np.isfinite(e)
    with np.errstate(invalid="ignore"):
        near = np.abs(a - e) <= RTOL * np.abs(e) + atol
    same_inf = ~np.isfinite(a) & ~np.isfinite(e) & ~nan_a & ~nan_e & (a == e)
    return (nan_a & nan_e) | (finite & near) | same_inf


def _absolute_tolerance(table: str, expected: NDArray[np.float64]) -> NDArray[np.float64]:
    """:data:`ATOL` scaled to the column (rows) or to each quantity (key-value tables)."""
    mags = np.where(np.isfinite(expected), np.abs(expected), 0.0)
    if table in RECORD_TABLES:
        return ATOL * mags
    return np.full(len(expected), ATOL * (float(mags.max()) if len(mags) else 0.0))


def _label(table: Table, row: int) -> str:
    """How a message names a row: its key, id or time."""
    for name in ("key", "target_id", "marker_id"):
        if name in table.columns:
            extra = ""
            if name == "marker_id" and "time" in table.columns:
                extra = f" at {float(table.columns['time'][row]):.6g} s"
            return f"row {row} ({name} {table.columns[name][row]}{extra})"
    if "time" in table.columns:
        return f"row {row} (time {float(table.columns['time'][row]):.6g} s)"
    return f"row {row}"


def compare_table(name: str, expected: Table, actual: Table) -> list[str]:
    """Differences between two versions of one digest table, first rows first (empty: same).

    Row counts and column names must agree; text columns must be equal; numbers within
    :data:`RTOL` and the scaled :data:`ATOL`, NaN where the other is NaN. At most
    :data:`MAX_LISTED` differing rows are listed, with the number of the others.
    """
    problems: list[str] = []
    if expected.names != actual.names:
        problems.append(
            f"{name}.csv: columns differ: expected {list(expected.names)}, got {list(actual.names)}"
        )
    if len(expected) != len(actual):
        problems.append(f"{name}.csv: {len(actual)} rows instead of {len(expected)}")
    n = min(len(expected), len(actual))
    bad_rows: dict[int, list[str]] = {}
    for col in expected.names:
        if col not in actual.columns:
            continue
        e, a = expected.columns[col][:n], actual.columns[col][:n]
        if col in TEXT_COLUMNS:
            differ = np.flatnonzero(np.asarray(e) != np.asarray(a))
        else:
            ef = np.asarray(e, dtype=np.float64)
            differ = np.flatnonzero(
                ~_close(np.asarray(a, np.float64), ef, _absolute_tolerance(name, ef))
            )
        for i in differ.tolist():
            ev, av = e[i], a[i]
            if col in TEXT_COLUMNS:
                bad_rows.setdefault(int(i), []).append(
                    f"{col} got {str(av)!r}, expected {str(ev)!r}"
                )
            else:
                delta = float(av) - float(ev)
                bad_rows.setdefault(int(i), []).append(
                    f"{col} got {float(av)!r}, expected {float(ev)!r} (diff {delta:.3g})"
                )
    for i in sorted(bad_rows)[:MAX_LISTED]:
        problems.append(f"{name}.csv {_label(expected, i)}: " + "; ".join(bad_rows[i]))
    if len(bad_rows) > MAX_LISTED:
        problems.append(f"{name}.csv: {len(bad_rows) - MAX_LISTED} more differing rows")
    return problems


def compare(expected: Mapping[str, Table], actual: Mapping[str, Table]) -> list[str]:
    """Differences between two digests (missing or extra tables, then per table)."""
    problems = []
    for stem in sorted(set(expected) - set(actual)):
        problems.append(f"{stem}.csv: expected but not produced any more")
    for stem in sorted(set(actual) - set(expected)):
        problems.append(f"{stem}.csv: produced but not in the committed files")
    for stem in sorted(set(expected) & set(actual)):
        problems += compare_table(stem, expected[stem], actual[stem])
    return problems


def report(name: str, problems: Sequence[str]) -> str:
    """The failure message: what differs and how to regenerate on purpose."""
    lines = [
        f"golden replay {name!r} differs from {expected_dir(name).relative_to(HERE.parents[1])}/"
        f" (rtol {RTOL:g}, atol {ATOL:g} x the column's scale):",
        *(f"  {p}" for p in problems),
        REGENERATE,
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python tests/golden/replay.py [--update | --check] [NAME ...]``."""
    parser = argparse.ArgumentParser(
        description="Golden replays (docs/golden.md): recompute the digests of the golden "
        "scenarios and write them (--update) or compare them with the committed files."
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--update", action="store_true", help="write tests/golden/expected/")
    mode.add_argument("--check", action="store_true", help="compare with the committed files")
    mode.add_argument("--digest", metavar="NAME", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument(
        "--jobs", type=int, default=2, help="replays run at once (default 2, one per core)"
    )
    parser.add_argument(
        "--fresh-cache",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="replay with a new, empty numba cache (no stale kernels; compiles everything "
        "once): the default of --update; --check uses numba's usual cache",
    )
    parser.add_argument("names", nargs="*", help=f"scenarios (default all: {scenario_names()})")
    args = parser.parse_args(argv)
    if args.digest is not None:  # the child process of golden_outputs
        if args.out is None:
            parser.error("--digest needs --out")
        try:
            _digest_child(args.digest, args.out)
        except GoldenError as exc:
            print(f"{args.digest}: {exc}", file=sys.stderr)
            return 1
        return 0
    names = args.names or scenario_names()
    unknown = [n for n in names if n not in scenario_names()]
    if unknown:
        parser.error(f"unknown scenario(s) {unknown}; known: {scenario_names()}")
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    fresh = args.update if args.fresh_cache is None else args.fresh_cache
    # each replay is its own process (golden_outputs): threads only wait for them
    with (
        tempfile.TemporaryDirectory(prefix="golden-numba-") as cache,
        ThreadPoolExecutor(max_workers=args.jobs) as pool,
    ):
        cache_dir = Path(cache) if fresh else None
        futures = {name: pool.submit(golden_outputs, name, cache_dir=cache_dir) for name in names}
        for future in futures.values():
            future.exception()  # wait before the cache folder goes
    status = 0
    for name, future in futures.items():
        try:
            digest = future.result()
            if args.update:
                files = write_expected(name, digest)
                rows = ", ".join(f"{p.stem} {len(digest[p.stem])}" for p in files)
                print(f"{name}: wrote {expected_dir(name)} ({rows} rows)")
                continue
            problems = compare(read_expected(name), digest)
        except GoldenError as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            status = 1
            continue
        if problems:
            print(report(name, problems), file=sys.stderr)
            status = 1
        else:
            print(f"{name}: same as the committed files")
    if args.update:
        print("now review `git diff tests/golden/expected` and commit it on purpose")
    return status


if __name__ == "__main__":
    sys.exit(main())
