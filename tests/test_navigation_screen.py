"""IMU screening (navigation.screen): clipped, stuck and garbage samples, the reconstruction
of clipped runs, and no false alarm on a clean stream."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from sweepmap.navigation.screen import CLIP_REPAIR_MAX_S, screen_imu
from sweepmap.sim.faults import FaultSpec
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
    without the repair THEN every clipped sample, and only those, is left out as clipped."""
    t, acc, gyro = _stream()
    limit = np.round(1.5 / CODE) * CODE
    clipped = acc[:, 0] >= limit
    acc[clipped, 0] = limit
    screen = screen_imu(t, acc, gyro, repair_clipped=False)
    np.testing.assert_array_equal(~screen.valid, clipped)
    assert set(screen.reason[clipped]) == {"clipped"}
    assert len(screen.intervals) >= 8  # one per cycle of 2.5 s


def test_clipped_runs_are_reconstructed_within_their_sd() -> None:
    """GIVEN the x accelerometer clipped at 1.5 m/s^2 (the motion reaches 2) WHEN screened
    THEN every clipped sample is found and kept, the other axes are untouched, and each run's
    reconstructed integral (the velocity it adds) errs within its sd and far less than the
    clipped readings do."""
    t, acc, gyro = _stream()
    truth = acc.copy()
    limit = np.round(1.5 / CODE) * CODE
    clipped = acc[:, 0] >= limit
    acc[clipped, 0] = limit
    screen = screen_imu(t, acc, gyro)
    assert screen.valid.all() and screen.intervals == ()
    np.testing.assert_array_equal(screen.reason == "clipped", clipped)
    assert len(screen.repaired) >= 8
    np.testing.assert_array_equal(screen.acc[:, 1:], acc[:, 1:])
    np.testing.assert_array_equal(screen.acc[~clipped], acc[~clipped])
    np.testing.assert_array_equal(screen.gyro, gyro)
    assert np.all(screen.acc[clipped, 0] >= limit)
    assert np.all(screen.acc_var[~clipped] == 0) and np.all(screen.acc_var[clipped, 0] > 0)
    dt = 1 / FS
    z, err, as_is = [], [], []
    for a, b, _ in screen.repaired:
        m = (t >= a - 1e-9) & (t <= b + 1e-9)
        e = np.sum(screen.acc[m, 0] - truth[m, 0]) * dt
        z.append(e / (np.sqrt(np.sum(screen.acc_var[m, 0])) * dt))
        err.append(e)
        as_is.append(np.sum(acc[m, 0] - truth[m, 0]) * dt)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.2 < rms < 1.2, rms
    assert np.sqrt(np.mean(np.square(err))) < 0.3 * np.sqrt(np.mean(np.square(as_is)))


def test_a_clip_too_long_to_reconstruct_is_left_out() -> None:
    """A component held at its limit for longer than ``CLIP_REPAIR_MAX_S`` is not guessed:
    those samples are left out (the filter bridges them as a gap)."""
    t, acc, gyro = _stream()
    k = int(np.argmax(acc[:, 0]))
    n = int(1.5 * CLIP_REPAIR_MAX_S * FS)
    acc[k : k + n, 0] = acc[:, 0].max()
    screen = screen_imu(t, acc, gyro)
    assert screen.counts["clipped"] >= n
    assert (~screen.valid).sum() >= n and screen.repaired == ()


def test_simulated_gyro_clips_are_reconstructed_honestly() -> None:
    """GIVEN pinpoint sweeps whose yaw rate exceeds a 1.2 rad/s gyroscope range (3 seeds,
    40 s) WHEN screened THEN the reconstructed runs' angle errors are covered by their sds
    (RMS of error/sd <= 1.2) and are a third or less of what the clipped readings leave."""
    z, err, as_is = [], [], []
    for seed in (1, 2, 3):
        base = load_scenario("pinpoint", seed=seed, duration_s=40.0)
        base = dataclasses.replace(base, reference_passes=())
        clean = simulate(base)
        raw = simulate(
            dataclasses.replace(base, faults=(FaultSpec("gyroscope", "saturated", value=1.2),))
        )
        screen = screen_imu(raw.imu.time, raw.imu.acc_i, raw.imu.gyro_i)
        t = raw.imu.time
        dt = float(np.median(np.diff(t)))
        for j in range(3):
            lab, _ = ndimage.label(screen.gyro_var[:, j] > 0)
            for (sl,) in ndimage.find_objects(lab):
                e = np.sum(screen.gyro[sl, j] - clean.imu.gyro_i[sl, j]) * dt
                z.append(e / (np.sqrt(np.sum(screen.gyro_var[sl, j])) * dt))
                err.append(e)
                as_is.append(np.sum(raw.imu.gyro_i[sl, j] - clean.imu.gyro_i[sl, j]) * dt)
    assert len(z) >= 30
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.2 < rms <= 1.2, rms
    assert np.sqrt(np.mean(np.square(err))) < np.sqrt(np.mean(np.square(as_is))) / 3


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
