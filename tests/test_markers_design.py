"""Marker design: ranking, palindromes, guaranteed separation, the CLI."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from sweepmap.cli import app
from sweepmap.markers import design_markers
from sweepmap.markers.design import _canonical_codes


def test_a_code_and_its_reversal_are_one_candidate() -> None:
    codes = _canonical_codes([4])
    assert ("FeAlFeAl" in codes) != ("AlFeAlFe" in codes)
    assert "FeFeFeFe" not in codes


def test_design_guarantees_its_separation_and_flags_palindromes() -> None:
    d = design_markers(3, disc_counts=(3, 4), min_separation=0.05)
    assert len(d.proposal) == 3
    assert d.min_separation >= 0.05
    pal = [c for c in d.ranking if c.palindrome]
    assert pal and all(c.direction_distance < 1e-6 for c in pal)
    assert all(c.direction_distance > 0.01 for c in d.ranking if not c.palindrome)
    with pytest.raises(ValueError, match="separation"):
        design_markers(6, disc_counts=(3, 4), min_separation=0.5)


def test_cli_markers_design() -> None:
    runner = CliRunner()
    ok = runner.invoke(app, ["markers", "design", "--count", "2", "--discs", "3"])
    assert ok.exit_code == 0, ok.output
    assert "proposal" in ok.output
    bad = runner.invoke(app, ["markers", "design", "--pitch", "0.01"])
    assert bad.exit_code == 2


def test_benchmark_markers_reduced() -> None:
    # a reduced Monte-Carlo run: it simulates, detects and scores; the figures are reported,
    # not asserted (see docs/markers.md for the acceptance status)
    from sweepmap.markers.evaluate import benchmark_markers

    r = benchmark_markers([1], duration_s=16.0)
    phys = r["physics"]
    assert phys["passes"] > 0
    assert 0.0 <= phys["recall"] <= 1.0
    assert 0.0 <= phys["identification"] <= phys["recall"]
    assert phys["false_per_10min"] >= 0.0
