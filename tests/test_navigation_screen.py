"""IMU screening (navigation.screen): clipped, stuck and garbage samples, and no false alarm
on a clean stream."""

from __future__ import annotations

import dataclasses

import numpy as np

from sweepmap.navigation.screen import screen_imu
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate

FS = 100.0
CODE = 0.0327  # the ADIS16405 accelerometer's LSB [m/s^2]


def _stream(seed: int = 0, seconds: float = 20.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, 1 / FS)
    acc = np.column_stack(
        [2.0 * np.sin(2 * np.pi * 0.4 * t), np.cos(2 * np.pi * 0.3 * t), np.full(t.size, 9.8)]
    )
    acc = np.round((acc + rng.normal(0, 0.05, acc.shape)) / CODE) * CODE
    gyro = (
        np.round(
            (0.5 * np.sin(2 * np.pi * 0.4 * t)[:, None] + rng.normal(0, 0.01, (t.size, 3))) / 1e-3
        )
        * 1e-3
    )
    return t, acc, gyro


def test_a_chance_dwell_on_the_top_code_is_not_a_clip() -> None:
    """GIVEN a clean quantised stream whose largest value is held for 6 samples at one peak
    (as a smooth peak can by chance) WHEN screened THEN nothing is left out."""
    t, acc, gyro = _stream()
    k = int(np.argmax(acc[:, 0]))
    top = acc[:, 0].max() + 5 * CODE  # this peak is the session's highest: the codes just
    acc[k - 3 : k, 0] = top - np.array([3, 2, 1]) * CODE  # below it are crossed once each,
    acc[k : k + 6, 0] = top  # then it dwells 60 ms on its top code
    screen = screen_imu(t, acc, gyro)
    assert screen.n_invalid == 0, screen.intervals


def test_a_sensor_that_clips_every_cycle_is_screened() -> None:
    """GIVEN the x accelerometer clipped at 1.5 m/s^2 (the motion reaches 2) WHEN screened
    THEN every clipped sample, and only those, is left out as clipped."""
    t, acc, gyro = _stream()
    limit = np.round(1.5 / CODE) * CODE
    clipped = acc[:, 0] >= limit
    acc[clipped, 0] = limit
    screen = screen_imu(t, acc, gyro)
    np.testing.assert_array_equal(~screen.valid, clipped)
    assert set(screen.reason[clipped]) == {"clipped"}
    assert len(screen.intervals) >= 8  # one per cycle of 2.5 s


def test_one_long_clip_is_screened() -> None:
    """One 0.2 s episode at a limit (a knock beyond the range) is a clip on its own."""
    t, acc, gyro = _stream()
    k = int(np.argmax(acc[:, 0]))
    acc[k - 10 : k + 10, 0] = acc[:, 0].max()
    screen = screen_imu(t, acc, gyro)
    assert screen.counts["clipped"] >= 20


def test_fault_free_area_scans_are_not_screened() -> None:
    """The two fault-free simulated area scans (of 20) whose accelerometer sat 5-6 samples on
    its top code at one peak, and which the screening used to cut, are left whole."""
    base = load_scenario("area-scan")
    for seed in (5, 11):
        sc = dataclasses.replace(base, seed=seed, reference_passes=())
        sc = dataclasses.replace(sc, detector=dataclasses.replace(sc.detector, enabled=False))
        s = simulate(sc)
        screen = screen_imu(s.imu.time, s.imu.acc_i, s.imu.gyro_i)
        assert screen.n_invalid == 0, (seed, screen.intervals)
