"""Writing the navigation outputs: ``trajectory.csv`` and ``nav_status.csv`` (docs/outputs.md)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from sweepmap.conventions import TRAJECTORY_OUTPUT_COLUMNS
from sweepmap.types import NavigationResult, NavTrajectory

#: Columns of nav_status.csv: one row per scalar measurement the filter considered.
NAV_STATUS_COLUMNS = (
    "time",
    "source",
    "innovation",
    "innovation_variance",
    "test_ratio",
    "status",
    "fused",
)
#: Columns of nav_resets.csv.
NAV_RESET_COLUMNS = ("time", "source", "state", "change")
_STATE_NAMES = (
    "easting",
    "northing",
    "upward",
    "v_east",
    "v_north",
    "v_up",
    "phi_east",
    "phi_north",
    "phi_up",
    "acc_bias_x",
    "acc_bias_y",
    "acc_bias_z",
    "gyro_bias_x",
    "gyro_bias_y",
    "gyro_bias_z",
    "ground_offset",
)


def write_trajectory(trajectory: NavTrajectory | NavigationResult, path: str | Path) -> Path:
    """Write trajectory.csv with exactly ``TRAJECTORY_OUTPUT_COLUMNS``.

    A NavigationResult writes its smoothed trajectory when available (``result.best``).
    Quaternions are written with ``w >= 0``.
    """
    traj = trajectory.best if isinstance(trajectory, NavigationResult) else trajectory
    q = np.where(traj.quat_nb[:, :1] < 0, -traj.quat_nb, traj.quat_nb)
    data = np.column_stack([traj.time, traj.position_n, q, traj.position_sd_n])
    assert data.shape[1] == len(TRAJECTORY_OUTPUT_COLUMNS)
    path = Path(path)
    np.savetxt(
        path,
        data,
        delimiter=",",
        header=",".join(TRAJECTORY_OUTPUT_COLUMNS),
        comments="",
        fmt="%.9g",
    )
    return path


def write_nav_status(result: NavigationResult, path: str | Path) -> Path:
    """Write nav_status.csv (``NAV_STATUS_COLUMNS``): per measurement row the time, source,
    innovation, its variance, test ratio, status (-1 not used, 0 rejected, 1 fused, 2 reset)
    and fused (0/1); and ``nav_resets.csv`` beside it (time, source, state, change) with one
    line per non-zero state change of every reset."""
    path = Path(path)
    tel = result.telemetry
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(NAV_STATUS_COLUMNS)
        for i in range(len(tel.time)):
            w.writerow(
                [
                    f"{tel.time[i]:.6f}",
                    tel.source[i],
                    f"{tel.innovation[i]:.6g}",
                    f"{tel.innovation_variance[i]:.6g}",
                    f"{tel.test_ratio[i]:.6g}",
                    int(tel.status[i]),
                    int(tel.status[i] >= 1),
                ]
            )
    with path.with_name("nav_resets.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(NAV_RESET_COLUMNS)
        for reset in result.resets:
            for name, value in zip(_STATE_NAMES, reset.state_change, strict=True):
                if value != 0.0:
                    w.writerow([f"{reset.time:.6f}", reset.source, name, f"{value:.6g}"])
    return path
