"""Cannot-analyse areas (sweepmap.imaging.quality) and their rows in the dig list."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from sweepmap.imaging.georef import flag_uncertain_positions
from sweepmap.imaging.quality import (
    POSITION_UNCERTAIN,
    problem_areas,
    read_areas,
    write_areas,
)
from sweepmap.targets.evaluate import score_targets
from sweepmap.targets.output import read_targets, with_areas, write_targets
from sweepmap.types import (
    FLAG_NAVIGATION_GAP,
    FLAG_OUTSIDE_NAVIGATION,
    FLAG_SATURATED,
    PositionedSamples,
    Targets,
    TruthTarget,
)


def _samples(n: int = 400) -> PositionedSamples:
    """A head sweeping east along northing 0 at 0.5 m/s, 50 Hz, sd 5 mm."""
    t = np.arange(n) / 50.0
    pos = np.column_stack([-1.0 + 0.01 * np.arange(n), np.zeros(n), np.full(n, 0.1)])
    return PositionedSamples(
        time=t,
        signal=np.zeros(n, complex),
        position_n=pos,
        quat_nb=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        position_sd_n=np.full((n, 3), 0.005),
        height=np.full(n, 0.1),
        flag=np.zeros(n, np.int64),
    )


def _with(s: PositionedSamples, **changes: object) -> PositionedSamples:
    import dataclasses

    return dataclasses.replace(s, **changes)  # type: ignore[arg-type]


def test_clean_samples_make_no_area() -> None:
    rep = problem_areas(_samples())
    assert rep.areas == ()
    assert rep.unpositioned == ()
    assert sum(rep.counts.values()) == 0


def test_each_reason_makes_its_own_area_holding_its_samples() -> None:
    """GIVEN a saturated run of 10 samples at one end and 5 samples with a 10 cm sd at the
    other, WHEN the areas are made, THEN there are two, with those reasons, each holding
    exactly its samples, and each as large as the union of the footprint discs."""
    s = _samples()
    flag = s.flag.copy()
    flag[20:30] = FLAG_SATURATED
    sd = s.position_sd_n.copy()
    sd[300:305, :2] = 0.10
    flagged = flag_uncertain_positions(_with(s, flag=flag, position_sd_n=sd), 0.05)
    rep = problem_areas(flagged, footprint_m=0.1)
    assert [a.reason for a in rep.areas] == ["detector saturated", POSITION_UNCERTAIN]
    sat, unc = rep.areas
    assert sat.n_samples == 10 and unc.n_samples == 5
    assert sat.t_start == pytest.approx(20 / 50) and sat.t_end == pytest.approx(29 / 50)
    # a stadium: 9 cm of track between the first and the last disc centre
    expect = math.pi * 0.1**2 + 0.09 * 0.2
    assert sat.area_m2 == pytest.approx(expect, rel=0.02)
    for a, rows in ((sat, range(20, 30)), (unc, range(300, 305))):
        for k in rows:
            assert a.polygon.covers(shapely.Point(s.position_n[k, :2]))
    assert not sat.polygon.intersects(unc.polygon)
    assert rep.counts["detector saturated"] == 10
    assert rep.counts[POSITION_UNCERTAIN] == 5


def test_a_sample_counts_once_under_its_first_reason() -> None:
    s = _samples()
    flag = s.flag.copy()
    flag[50:60] = FLAG_SATURATED | FLAG_NAVIGATION_GAP
    rep = problem_areas(_with(s, flag=flag))
    assert [a.reason for a in rep.areas] == ["detector saturated"]
    assert rep.counts["navigation gap"] == 0


def test_unpositioned_samples_are_time_intervals_not_areas() -> None:
    s = _samples()
    flag = s.flag.copy()
    pos = s.position_n.copy()
    flag[:5] = FLAG_OUTSIDE_NAVIGATION
    pos[:5] = np.nan
    flag[-3:] = FLAG_OUTSIDE_NAVIGATION
    pos[-3:] = np.nan
    rep = problem_areas(_with(s, flag=flag, position_n=pos))
    assert rep.areas == ()
    assert [u[2] for u in rep.unpositioned] == [5, 3]
    assert rep.unpositioned[0][0] == 0.0
    assert rep.counts["unpositioned"] == 8


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="footprint"):
        problem_areas(_samples(), footprint_m=0.0)
    with pytest.raises(ValueError, match="max_position_sd"):
        flag_uncertain_positions(_samples(), -1.0)


def _objects(n: int) -> Targets:
    return Targets(
        target_id=np.array([f"T{k + 1}" for k in range(n)]),
        position_n=np.column_stack([np.linspace(-0.5, 0.5, n), np.zeros(n), np.full(n, -0.05)]),
        position_sd_n=np.full((n, 3), 0.005),
        polarizability=np.full(n, 1e-7 + 1e-8j),
        polarizability_sd=np.full(n, 1e-9),
        principal=np.full((n, 3), np.nan, dtype=complex),
        snr=np.linspace(10.0, 50.0, n),
        material=np.array(["ferrous"] * n),
        diameter=np.full(n, 0.01),
        p_threat=np.linspace(0.2, 0.9, n),
        category=np.array(["dig", "cannot-analyse", "cannot-decide"] * (n // 3)),
        label=np.array([""] * n),
        fit_rmse=np.full(n, 0.01),
        area_m2=np.full(n, np.nan),
    )


def test_dig_list_keeps_every_object_and_lists_each_area(tmp_path: Path) -> None:
    """GIVEN 6 objects and 2 problem areas, WHEN the areas join the dig list, THEN all 6
    objects are still there, the areas are cannot-analyse rows after the unknown objects
    (largest first) and before cannot-decide, the file round trips, and the areas are not
    counted as false targets against truth."""
    s = _samples()
    flag = s.flag.copy()
    flag[20:30] = FLAG_SATURATED
    flag[200:201] = FLAG_SATURATED
    areas = problem_areas(_with(s, flag=flag), footprint_m=0.1)
    assert len(areas.areas) == 2
    t = with_areas(_objects(6), areas)
    assert len(t) == 8
    assert set(t.target_id) >= {f"T{k}" for k in range(1, 7)}
    assert list(t.target_id[t.is_area]) == ["A1", "A2"]
    cat = list(t.category)
    first_decide = cat.index("cannot-decide")
    area_rows = np.flatnonzero(t.is_area)
    assert all(cat[k] == "cannot-analyse" for k in area_rows)
    assert area_rows.max() < first_decide
    unknown_objects = np.flatnonzero(~t.is_area & (t.category == "cannot-analyse"))
    assert area_rows.min() > unknown_objects.max()
    assert t.area_m2[area_rows[0]] > t.area_m2[area_rows[1]]
    assert np.all(np.isnan(t.position_n[t.is_area, 2]))

    path = write_targets(t, tmp_path / "targets.csv")
    back = read_targets(path)
    assert list(back.target_id) == list(t.target_id)
    np.testing.assert_allclose(back.area_m2, t.area_m2, equal_nan=True)

    truth = [
        TruthTarget(f"x{k}", "sphere", "steel", 0.01, float(t.position_n[k, 0]), 0.0, 0.05, False)
        for k in np.flatnonzero(~t.is_area)
    ]
    score = score_targets(t, truth)
    assert score.n_false == 0
    assert score.n_detected == 6


def test_areas_file_round_trips(tmp_path: Path) -> None:
    s = _samples()
    flag = s.flag.copy()
    flag[100:140] = FLAG_NAVIGATION_GAP
    rep = problem_areas(_with(s, flag=flag))
    path = write_areas(rep, tmp_path / "cannot_analyse.csv")
    rows = read_areas(path)
    assert len(rows) == 1
    assert rows[0]["reason"] == "navigation gap"
    assert rows[0]["n_samples"] == 40
    poly = rows[0]["polygon"]
    assert isinstance(poly, shapely.Polygon)
    assert poly.area == pytest.approx(rep.areas[0].area_m2, rel=1e-3)
    assert read_areas(tmp_path / "absent.csv") == []
    (tmp_path / "bad.csv").write_text("area_id,reason\nA1,x\n")
    with pytest.raises(ValueError, match="missing columns"):
        read_areas(tmp_path / "bad.csv")
