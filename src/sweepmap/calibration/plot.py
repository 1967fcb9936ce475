"""The calibration plot: |y| deviations per static position before and after (thesis Fig. 6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sweepmap.calibration.run import CalibrationRun


def plot_calibration(run: CalibrationRun, path: str | Path) -> Path:
    """Write a PNG with one panel per calibrated triad: the magnitude error of each static
    position before and after calibration (accelerometer in mg, magnetometer in uT), and
    the gyroscope's gravity-direction residual per motion (deg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = 2 + (run.mag_error_before is not None)
    fig, axes = plt.subplots(panels, 1, figsize=(8, 2.6 * panels), constrained_layout=True)
    k = np.arange(1, len(run.acc_error_before) + 1)
    to_mg = 1e3 / run.gravity
    ax = axes[0]
    ax.plot(k, run.acc_error_before * to_mg, "o-", color="tab:red", label="before")
    ax.set_ylabel("|a| - g, before [mg]", color="tab:red")
    twin = ax.twinx()
    twin.plot(k, run.acc_error_after * to_mg, "s-", color="tab:blue", label="after")
    twin.set_ylabel("after [mg]", color="tab:blue")
    cal = run.calibration.accelerometer
    assert cal is not None
    ax.set_title(
        f"accelerometer ({cal.method}): RMSE {cal.rmse_before * to_mg:.2f} mg before, "
        f"{cal.rmse_after * to_mg:.3f} mg after, {len(k)} positions"
    )
    ax.set_xlabel("static position")
    row = 1
    if run.mag_error_before is not None and run.mag_error_after is not None:
        ax = axes[row]
        row += 1
        mag = run.calibration.magnetometer
        ax.plot(k, run.mag_error_before, "o-", color="tab:red")
        ax.set_ylabel("|B| - |B_ref|, before [uT]", color="tab:red")
        twin = ax.twinx()
        twin.plot(k, run.mag_error_after, "s-", color="tab:blue")
        twin.set_ylabel("after [uT]", color="tab:blue")
        if mag is not None:
            ax.set_title(
                f"magnetometer: |B_ref| {run.field_ut:.2f} uT, RMSE {mag.rmse_before:.2f} uT "
                f"before, {mag.rmse_after:.3f} uT after"
            )
        ax.set_xlabel("static position")
    ax = axes[row]
    gyro = run.calibration.gyroscope
    if run.gyro_residual_deg is not None and gyro is not None:
        m = np.arange(1, len(run.gyro_residual_deg) + 1)
        ax.bar(m, run.gyro_residual_deg, color="tab:blue")
        ax.set_title(
            f"gyroscope: gravity-direction residual per motion, RMS {gyro.rmse_after:.3f} deg"
        )
    ax.set_xlabel("motion between static positions")
    ax.set_ylabel("residual [deg]")
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
