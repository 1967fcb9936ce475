"""Golden replays (issue 10): fixed simulated sessions whose outputs are committed.

The replays (``tests/golden/replay.py``, docs/golden.md) simulate each scenario of
``tests/golden/scenarios/`` with its seed, process it like a user and compare a digest of the
outputs with ``tests/golden/expected/<name>/``: any change of behaviour fails here until the
new outputs are committed on purpose (``make golden``). The other tests check that the
comparison catches what it must and lets through only floating-point noise, and that the
committed files keep the output contracts of docs/outputs.md.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sweepmap.conventions import (
    MARKER_FIX_COLUMNS,
    MATERIAL_CLASSES,
    TARGET_CATEGORIES,
    TARGET_COLUMNS,
)
from sweepmap.sim.scenario import load_scenario
from sweepmap.targets.output import EXTRA_COLUMNS

_REPLAY = Path(__file__).resolve().parent / "golden" / "replay.py"
_spec = importlib.util.spec_from_file_location("golden_replay", _REPLAY)
assert _spec is not None and _spec.loader is not None
replay = importlib.util.module_from_spec(_spec)
sys.modules["golden_replay"] = replay
_spec.loader.exec_module(replay)

Table = replay.Table
#: a digest per scenario: name -> file stem -> Table (the module is loaded by path, so Any)
Digests = dict[str, dict[str, Any]]
SCENARIOS = replay.scenario_names()
SURVEYS = [n for n in SCENARIOS if load_scenario(replay.scenario_path(n)).kind == "survey"]


def _with(table: Any, column: str, row: int, value: object) -> Any:
    """A copy of ``table`` with one cell changed.

    Text columns are fixed-width numpy strings: writing a longer value into one would
    truncate it ('cannot-decide' is 13 characters, 'likely-clutter' 14), so the changed
    column is widened to hold the new value first."""
    columns = {k: v.copy() for k, v in table.columns.items()}
    if columns[column].dtype.kind == "U":
        columns[column] = columns[column].astype(np.result_type(columns[column], np.array([value])))
    columns[column][row] = value
    return Table(columns)


def _record(table: Any, key: str) -> float:
    """The number of a key-value table's ``key``."""
    rows = np.flatnonzero(table.columns["key"] == key)
    assert len(rows) == 1, f"{key} appears {len(rows)} times"
    return float(table.columns["number"][rows[0]])


@pytest.fixture(scope="module")
def committed() -> Digests:
    return {name: replay.read_expected(name) for name in SCENARIOS}


# --- the replays themselves -------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_replay_reproduces_the_committed_outputs(name: str) -> None:
    """GIVEN a golden scenario and its committed digest, WHEN it is simulated and processed
    again from scratch, THEN every table has the same rows, the same text exactly and numbers
    within rtol 1e-6 (the replay is bit-for-bit reproducible: docs/golden.md)."""
    expected = replay.read_expected(name)
    actual = replay.golden_outputs(name)
    problems = replay.compare(expected, actual)
    if problems:
        pytest.fail(replay.report(name, problems), pytrace=False)


def test_every_scenario_has_committed_outputs_and_nothing_else() -> None:
    """GIVEN the scenario folder and the expected folder, THEN they name the same replays
    (a scenario without outputs, or outputs of a removed scenario, is an error)."""
    on_disk = sorted(p.name for p in replay.EXPECTED.iterdir() if p.is_dir())
    assert on_disk == SCENARIOS
    assert {"pinpoint", "area-scan", "calibration"} <= set(SCENARIOS)


@pytest.mark.parametrize("name", SURVEYS)
def test_committed_survey_outputs_keep_the_output_contracts(name: str, committed: Digests) -> None:
    """GIVEN a committed survey digest, THEN its tables have the columns of docs/outputs.md,
    the trajectory is sampled at ~1 Hz over the whole session, every fix names a marker of
    the scenario, every target a known material and category, and run.json's stages all
    succeeded (so a regeneration cannot silently commit a broken run)."""
    digest = committed[name]
    scenario = load_scenario(replay.scenario_path(name))
    assert set(digest) == {"trajectory", "marker_fixes", "targets", "run"}

    traj = digest["trajectory"]
    assert traj.names == replay.TRAJECTORY_COLUMNS
    steps = np.diff(traj.columns["time"])
    assert np.all(np.abs(steps - 1.0) < 0.02)  # IMU stamps at 100 Hz: the first of each second
    assert traj.columns["time"][-1] > scenario.duration_s - 2.0
    sd = np.column_stack([traj.columns[f"sd_{c}"] for c in ("easting", "northing", "upward")])
    assert np.all(sd > 0) and np.all(np.isfinite(sd))

    fixes = digest["marker_fixes"]
    assert fixes.names == MARKER_FIX_COLUMNS
    assert len(fixes) >= 1
    assert set(fixes.columns["marker_id"]) <= {m.id for m in scenario.markers}
    assert np.all(np.diff(fixes.columns["time"]) > 0)

    targets = digest["targets"]
    assert targets.names == (*TARGET_COLUMNS, *EXTRA_COLUMNS)
    assert len(targets) >= 1
    assert set(targets.columns["category"]) <= set(TARGET_CATEGORIES)
    assert set(targets.columns["material"]) <= set(MATERIAL_CLASSES)
    np.testing.assert_array_equal(targets.columns["rank"], np.arange(1, len(targets) + 1))

    run = digest["run"]
    stages = {
        str(k)[len("stages.") :]: str(t)
        for k, t in zip(run.columns["key"], run.columns["text"], strict=True)
        if str(k).startswith("stages.")
    }
    assert set(stages) >= {"session", "markers", "navigation", "imaging", "targets", "report"}
    assert not [s for s in stages.values() if s.startswith("failed")], stages
    # a path of the machine in the digest would make it fail elsewhere (the replay's own
    # temporary directory is already replaced by a placeholder)
    assert not any("/tmp/" in str(t) or "/work/" in str(t) for t in run.columns["text"])


def test_committed_calibration_recovers_a_plausible_device(
    committed: Digests,
) -> None:
    """GIVEN the committed calibration digest (36-position routine, thesis section 5.2.1),
    THEN the inertial scale factors are within 1 % of one and the magnetometer's within 5 %
    (soft iron), the accelerometer fit leaves < 10 mg,
    the magnetometer reference is the IGRF magnitude at Prague (~49.5 uT), and the 36 poses
    plus the initial static were found -- the digest holds the numbers of a working fit."""
    cal, run = committed["calibration"]["calibration"], committed["calibration"]["run"]
    for triad, within in (("accelerometer", 0.01), ("gyroscope", 0.01), ("magnetometer", 0.05)):
        for k in range(3):
            assert abs(_record(cal, f"{triad}.scale[{k}]") - 1.0) < within
    assert _record(cal, "accelerometer.rmse_after") < 0.01 * 9.81
    assert _record(cal, "accelerometer.rmse_after") < _record(cal, "accelerometer.rmse_before")
    assert 45.0 < _record(cal, "magnetometer.reference") < 55.0
    assert _record(run, "static_intervals") == 37
    assert not any(str(k).startswith(("created", "source")) for k in cal.columns["key"])


# --- the comparison ---------------------------------------------------------------------------
def test_an_unchanged_digest_compares_equal(committed: Digests) -> None:
    for digest in committed.values():
        assert replay.compare(digest, digest) == []


def test_a_change_above_the_tolerance_is_reported_with_its_row_and_how_to_regenerate(
    committed: Digests,
) -> None:
    """GIVEN the pinpoint targets, WHEN one easting moves by 10 x the tolerance (a few um),
    THEN exactly that cell is reported, with the target id, both values, and `make golden`;
    a move of a tenth of the tolerance (floating-point noise) passes."""
    targets = committed["pinpoint"]["targets"]
    e = float(targets.columns["easting"][0])
    scale = float(np.nanmax(np.abs(targets.columns["easting"])))
    tol = replay.RTOL * abs(e) + replay.ATOL * scale
    assert 0 < tol < 1e-5  # tight: a micrometre-level shift of a dig position is caught

    bumped = _with(targets, "easting", 0, e + 10 * tol)
    problems = replay.compare_table("targets", targets, bumped)
    assert len(problems) == 1
    target_id = targets.columns["target_id"][0]
    assert f"row 0 (target_id {target_id})" in problems[0] and "easting" in problems[0]
    message = replay.report("pinpoint", problems)
    assert "make golden" in message and "commit" in message and "targets.csv" in message

    assert (
        replay.compare_table("targets", targets, _with(targets, "easting", 0, e + tol / 10)) == []
    )


def test_text_row_count_nan_and_column_changes_are_all_caught(
    committed: Digests,
) -> None:
    """GIVEN committed tables, WHEN a category, a marker id, the row count, a NaN, a
    column name or a whole table changes, THEN each is reported; NaN where NaN was passes."""
    targets = committed["pinpoint"]["targets"]
    fixes = committed["pinpoint"]["marker_fixes"]
    # the row and the category come from the file: the golden session's dig list is short
    # and changes with the code (it had one row in an experiment of 2026-12-25)
    row = len(targets) - 1
    assert row >= 0
    other = "likely-clutter" if targets.columns["category"][row] != "likely-clutter" else "dig"
    (p,) = replay.compare_table("targets", targets, _with(targets, "category", row, other))
    assert "category" in p and other in p and f"row {row}" in p

    mid = "M2" if fixes.columns["marker_id"][0] != "M2" else "M1"
    (p,) = replay.compare_table("marker_fixes", fixes, _with(fixes, "marker_id", 0, mid))
    assert "marker_id" in p and "row 0" in p

    shorter = fixes.select(np.arange(len(fixes) - 1))
    problems = replay.compare_table("marker_fixes", fixes, shorter)
    assert problems == [f"marker_fixes.csv: {len(fixes) - 1} rows instead of {len(fixes)}"]

    finite_row = int(np.flatnonzero(np.isfinite(targets.columns["depth"]))[0])
    (p,) = replay.compare_table("targets", targets, _with(targets, "depth", finite_row, math.nan))
    assert "depth got nan, expected " in p
    nan = Table({"time": np.array([1.0, math.nan]), "marker_id": np.array(["M1", "M2"])})
    assert replay.compare_table("marker_fixes", nan, Table(dict(nan.columns))) == []
    (p,) = replay.compare_table("marker_fixes", nan, _with(nan, "time", 1, 2.0))
    assert "row 1" in p and "time got 2.0, expected nan" in p

    renamed = Table({("speed_m_s" if k == "speed" else k): v for k, v in fixes.columns.items()})
    assert any("columns differ" in q for q in replay.compare_table("marker_fixes", fixes, renamed))

    digest = committed["pinpoint"]
    fewer = {k: v for k, v in digest.items() if k != "marker_fixes"}
    assert replay.compare(digest, fewer) == ["marker_fixes.csv: expected but not produced any more"]
    assert replay.compare(fewer, digest) == [
        "marker_fixes.csv: produced but not in the committed files"
    ]


def test_a_wholesale_change_lists_only_the_first_rows(
    committed: Digests,
) -> None:
    traj = committed["pinpoint"]["trajectory"]
    moved = Table({**traj.columns, "northing": traj.columns["northing"] + 0.01})
    problems = replay.compare_table("trajectory", traj, moved)
    assert len(problems) == replay.MAX_LISTED + 1
    assert problems[0].startswith("trajectory.csv row 0 (time ")
    assert problems[-1] == f"trajectory.csv: {len(traj) - replay.MAX_LISTED} more differing rows"


def test_key_value_tables_scale_the_tolerance_to_each_quantity(
    committed: Digests,
) -> None:
    """GIVEN run.csv, where a gain of 1e4 and a time offset of 1e-2 s share one column, WHEN
    the smallest nonzero quantity changes by 1e-5 of itself, THEN it is caught although the
    change is far below what the gain's tolerance would allow."""
    run = committed["pinpoint"]["run"]
    numbers = run.columns["number"]
    finite = np.isfinite(numbers) & (numbers != 0)
    row = int(np.flatnonzero(finite)[np.argmin(np.abs(numbers[finite]))])
    assert np.nanmax(np.abs(numbers)) > 1e4 * abs(numbers[row])
    (p,) = replay.compare_table("run", run, _with(run, "number", row, numbers[row] * (1 + 1e-5)))
    assert str(run.columns["key"][row]) in p


# --- the digest's pieces ----------------------------------------------------------------------
def test_tables_round_trip_through_csv_exactly(tmp_path: Path) -> None:
    """Numbers are written as the shortest text that reads back to the same float, so a
    committed file holds exactly what the replay computed."""
    values = np.array([1 / 3, -2.5e-300, 1e300, -0.0, math.nan, math.inf, 123456789.123456789])
    labels = np.array(["007", 'with "quotes", commas', "", "M1", "ä", "x", "y"], dtype=np.str_)
    table = Table({"time": values, "marker_id": labels})
    table.write_csv(tmp_path / "t.csv")
    back = Table.read_csv(tmp_path / "t.csv")
    assert back.names == table.names
    np.testing.assert_array_equal(back.columns["marker_id"], labels)
    a, b = back.columns["time"], values
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(b)
    assert a[ok].tobytes() == b[ok].tobytes()  # bit for bit, the sign of -0.0 included


def test_flattened_records_keep_numbers_text_and_nulls_apart() -> None:
    doc = {"b": {"x": [1.5, 2], "ok": True}, "a": "done: 3 fixes", "n": None}
    table = replay.records(replay.flatten(doc))
    assert list(table.columns["key"]) == ["a", "b.ok", "b.x[0]", "b.x[1]", "n"]
    assert list(table.columns["text"]) == ["done: 3 fixes", "true", "", "", "null"]
    np.testing.assert_array_equal(table.columns["number"][2:4], [1.5, 2.0])
    assert np.isnan(table.columns["number"][[0, 1, 4]]).all()


def test_decimation_keeps_the_first_sample_of_every_second() -> None:
    rng = np.random.default_rng(4)
    t = 0.0093 + np.arange(3000) / 100.0 + rng.uniform(-2e-4, 2e-4, 3000)
    cols = {c: np.zeros(3000) for c in replay.TRAJECTORY_COLUMNS}
    cols["time"] = t
    out = replay.decimate(Table({**cols, "qw": np.ones(3000)}))
    kept = out.columns["time"]
    assert out.names == replay.TRAJECTORY_COLUMNS
    assert len(kept) == 30 and kept[0] == t[0]
    marks = t[0] + np.arange(30)
    # each kept stamp is the first at or after its whole second
    idx = np.searchsorted(t, kept)
    assert np.all(kept >= marks - 1e-9) and np.all(t[idx - 1][1:] < marks[1:])


def test_an_unknown_scenario_is_a_clear_error() -> None:
    with pytest.raises(replay.GoldenError, match=r"no golden scenario 'nope'.*known: "):
        replay.golden_outputs("nope")
    with pytest.raises(replay.GoldenError, match="no committed golden outputs for 'nope'"):
        replay.read_expected("nope")
