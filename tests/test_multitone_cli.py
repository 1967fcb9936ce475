"""CLI of issue 7: spectra-simulate writes a recording, spectra reads it back."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from sweepmap.cli import app

runner = CliRunner()


def test_simulate_then_spectra(tmp_path: Path) -> None:
    rec = tmp_path / "chrome.parquet"
    r = runner.invoke(app, ["spectra-simulate", "--object", "chrome-steel:20mm", "--out",
                            str(rec), "--duration", "0.04", "--seed", "3"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "chrome-air.parquet").is_file()
    out = tmp_path / "out"
    r = runner.invoke(app, ["spectra", str(rec), "--out", str(out), "--no-classify"])
    assert r.exit_code == 0, r.output
    assert "9500.0 Hz" in r.output
    assert (out / "spectrum.png").stat().st_size > 10_000
    with (out / "spectrum.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 10
    ph = np.array([float(row["phase_deg"]) for row in rows])
    # a permeable sphere: phase starts near 0 deg and turns towards the conductor side
    assert -15 < ph[0] < 0 and np.all(np.diff(ph) < 0.5)


def test_spectra_errors_are_messages(tmp_path: Path) -> None:
    r = runner.invoke(app, ["spectra", str(tmp_path / "none.parquet"), "--out", str(tmp_path)])
    # the console wraps a long path at its width: compare with the line breaks taken out
    assert r.exit_code == 2 and "no such recording" in " ".join(r.output.split())
    r = runner.invoke(app, ["spectra-simulate", "--object", "bronze20", "--out",
                            str(tmp_path / "x.parquet")])
    assert r.exit_code == 2 and "MATERIAL" in r.output
    r = runner.invoke(app, ["spectra-simulate", "--lateral-mm", "1", "--out",
                            str(tmp_path / "x.parquet")])
    assert r.exit_code == 2 and "x,y" in r.output
