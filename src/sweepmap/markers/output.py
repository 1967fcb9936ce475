"""Outputs of the markers stage: ``marker_fixes.csv`` (docs/outputs.md) and detection plots."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from sweepmap.conventions import MARKER_FIX_COLUMNS
from sweepmap.markers.detect import Detection, MarkerDetection, _Fitter
from sweepmap.types import MarkerFixes, Session


def write_marker_fixes(fixes: MarkerFixes, path: Path | str) -> Path:
    """Write ``marker_fixes.csv`` with exactly ``conventions.MARKER_FIX_COLUMNS``.

    Parameters
    ----------
    fixes : MarkerFixes
    path : path of the CSV file (parent directories are created).

    Returns
    -------
    Path
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MARKER_FIX_COLUMNS)
        for k in range(len(fixes)):
            w.writerow(
                [
                    repr(float(fixes.time[k])),
                    str(fixes.marker_id[k]),
                    repr(float(fixes.position_n[k, 0])),
                    repr(float(fixes.position_n[k, 1])),
                    repr(float(fixes.speed[k])),
                    repr(float(fixes.sd_along[k])),
                    repr(float(fixes.sd_across[k])),
                    repr(float(fixes.score[k])),
                ]
            )
    return out


def plot_detection(
    session: Session,
    result: MarkerDetection,
    detection: Detection,
    path: Path | str | None = None,
) -> Figure:
    """Plot one detection: the signal's re and im over the fitted window and the fitted
    marker imprint (gain applied) on top of the fitted baseline.

    Parameters
    ----------
    session : Session -- the session the detection came from.
    result : MarkerDetection -- for the templates and the noise level.
    detection : Detection
    path : optional PNG file to write (the figure is returned either way).

    Returns
    -------
    matplotlib.figure.Figure
    """
    assert session.detector is not None
    if detection.motion is not None:
        return _plot_motion_detection(session, result, detection, path)
    bank = result.bank
    mk = next(m for m in session.markers if m.id == detection.marker_id)
    t = session.detector.time - bank.latency_s
    z = session.detector.signal
    sel = (t >= detection.window[0]) & (t <= detection.window[1])
    fitter = _Fitter(bank, mk, result.noise_v, 1.0)
    tau = t[sel] - detection.params[0]
    tf = np.linspace(tau[0], tau[-1], 400)
    m = detection.gain * fitter.imprint(tf, detection.params[1:])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(tau, z[sel].real, "o", ms=3, color="C0", label="re")
    ax.plot(tau, z[sel].imag, "o", ms=3, color="C3", label="im")
    base = np.interp(0.0, tau, z[sel].real) - np.interp(0.0, tf, m.real)
    base_i = np.interp(0.0, tau, z[sel].imag) - np.interp(0.0, tf, m.imag)
    ax.plot(tf, m.real + base, "-", color="C0", lw=1, label="fit re (offset)")
    ax.plot(tf, m.imag + base_i, "-", color="C3", lw=1, label="fit im (offset)")
    return _finish(fig, ax, detection, path)


def _plot_motion_detection(
    session: Session, result: MarkerDetection, detection: Detection, path: Path | str | None
) -> Figure:
    """A motion-prior detection: the signal over the fitted window and the fitted imprint
    plus the window's quadratic complex baseline (the fit projects it out; here it is
    re-estimated by least squares from signal minus imprint, for display).

    The samples are drawn in the transit's time base: the detector's time stamps less the
    templates' latency and the latency estimated from the survey, both of which the transit
    time ``params[0]`` has had removed."""
    assert session.detector is not None and detection.motion is not None
    fit = detection.motion
    latency = result.bank.latency_s + (result.latency.latency_s if result.latency else 0.0)
    t = session.detector.time[fit.index] - latency
    z = session.detector.signal[fit.index]
    tau = t - float(detection.params[0])
    basis = np.vander(tau, 3)
    coef, *_ = np.linalg.lstsq(basis, z - fit.model_v, rcond=None)
    model = fit.model_v + basis @ coef
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(tau, z.real, "o", ms=3, color="C0", label="re")
    ax.plot(tau, z.imag, "o", ms=3, color="C3", label="im")
    ax.plot(tau, model.real, "-", color="C0", lw=1, label="fit re (imprint + baseline)")
    ax.plot(tau, model.imag, "-", color="C3", lw=1, label="fit im (imprint + baseline)")
    return _finish(fig, ax, detection, path)


def _finish(fig: Figure, ax: Axes, detection: Detection, path: Path | str | None) -> Figure:
    """Title (marker, transit, speed, height, verdict), labels, legend; write ``path``."""
    ax.axvline(0.0, color="k", lw=0.5)
    state = "accepted" if detection.accepted else f"rejected: {detection.reason}"
    ax.set_title(
        f"{detection.marker_id} at {detection.params[0]:.3f} s, v = {detection.params[1]:.2f} m/s,"
        f" h = {detection.params[3] * 1e3:.0f} mm ({state})",
        fontsize=8,
    )
    ax.set_xlabel("time from transit [s]")
    ax.set_ylabel("detector output [V]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        fig.savefig(Path(path), dpi=100)
    return fig
