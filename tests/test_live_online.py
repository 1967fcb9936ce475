"""Online processing: the incremental navigator, online marker fixes, the alarm, and the live
loop (no sample dropped at 10x over UDP; malformed input counted, never fatal)."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sweepmap.io.session import write_session
from sweepmap.live import protocol as pr
from sweepmap.live.online import AlarmDetector, LiveProcessor
from sweepmap.live.replay import FrameEncoder, schedule, session_messages
from sweepmap.live.run import LiveRun, run_live
from sweepmap.navigation import navigate
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.types import Session


@pytest.fixture(scope="module")
def session() -> Session:
    return simulate(load_scenario("pinpoint", seed=1, duration_s=20))


def _feed(
    session: Session, markers: bool, speed: float | None, blocking: bool = False
) -> LiveProcessor:
    msgs = session_messages(session)
    due = schedule(msgs, speed or 1.0)
    enc, dec = FrameEncoder(), pr.Decoder()
    proc = LiveProcessor(markers_online=markers, marker_blocking=blocking)
    for f in dec.feed_datagram(enc.encode(msgs[0])):
        proc.handle(f)  # the hello: the marker worker builds its templates
    assert proc.wait_ready()
    t0 = time.perf_counter()
    for m, d in zip(msgs[1:], due[1:], strict=True):
        if speed is not None:
            wait = t0 + d - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        for f in dec.feed_datagram(enc.encode(m)):
            proc.handle(f)
        proc.poll()
    time.sleep(0.2)
    proc.poll()
    proc.close()
    return proc


def _rms_error(session: Session, t: np.ndarray, p: np.ndarray, t_min: float) -> np.ndarray:
    assert session.truth is not None
    tr = session.truth.trajectory
    truth = np.column_stack([np.interp(t, tr.time, tr.position_n[:, i]) for i in range(3)])
    sel = t > t_min
    return np.sqrt(np.mean((p[sel] - truth[sel]) ** 2, axis=0))


def test_online_filter_matches_the_offline_causal_filter(session: Session) -> None:
    proc = _feed(session, markers=False, speed=None)
    nav = proc.navigator
    assert nav is not None and nav.initialised
    traj = nav.trajectory(-np.inf, nav.t[nav.k_def])
    off = navigate(session, None, smooth=False).filtered
    k = len(traj.time)
    np.testing.assert_array_equal(traj.time, off.time[:k])
    # same filter, same aiding sources built on windows: the same error budget against truth
    e_on = _rms_error(session, traj.time, traj.position_n, 6.0)
    e_off = _rms_error(session, off.time[:k], off.position_n[:k], 6.0)
    assert np.all(e_on <= 1.25 * e_off + 0.01)
    # and close to each other during the initial static period (alignment is the same)
    static = traj.time < 4.5
    assert np.max(np.abs(traj.position_n[static] - off.position_n[:k][static])) < 2e-3
    assert nav.fused_per_source["static_velocity"] > 0 and nav.fused_per_source["turn_zupt"] > 0


def test_online_marker_fixes_bound_the_drift(session: Session) -> None:
    unaided = _feed(session, markers=False, speed=None).navigator
    # blocking: every detection window finishes before the next sample, so the figure does
    # not depend on the machine's speed (a cold numba cache, a loaded CI machine)
    aided_proc = _feed(session, markers=True, speed=None, blocking=True)
    aided = aided_proc.navigator
    assert unaided is not None and aided is not None
    assert aided_proc.state.fixes >= 5
    assert aided.fused_per_source.get("marker_position", 0) >= 2 * 4
    t_end = min(unaided.t[unaided.k_def], aided.t[aided.k_def])
    a = aided.trajectory(-np.inf, t_end)
    u = unaided.trajectory(-np.inf, t_end)
    e_a = _rms_error(session, a.time, a.position_n, 10.0)
    e_u = _rms_error(session, u.time, u.position_n, 10.0)
    # along the marker axis (easting) the fixes pin the position
    assert e_a[0] < 0.5 * e_u[0]


def test_alarm_fires_on_a_target_not_on_noise() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0, 60, 0.02)
    z = 0.3 + 0.001 * t + 0.004 * (rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    al = AlarmDetector()
    starts = [al.update(float(a), complex(b)) for a, b in zip(t, z, strict=True)]
    assert sum(starts) == 0
    assert 0.003 < al.sigma < 0.005  # the noise sd per component
    z2 = z + 0.5 * np.exp(-(((t - 30.0) / 0.15) ** 2))
    al2 = AlarmDetector()
    starts = [al2.update(float(a), complex(b)) for a, b in zip(t, z2, strict=True)]
    assert sum(starts) == 1
    assert abs(al2.last_time - 30.0) < 0.3 and al2.last_peak > 0.4


class _ListSource:
    datagram = False
    description = "test"

    def __init__(self, chunks: list[bytes]) -> None:
        self.chunks = chunks
        self.finished = False

    def receive(self, timeout: float) -> list[bytes]:
        if not self.chunks:
            self.finished = True
            return []
        return [self.chunks.pop(0)]

    def close(self) -> None:
        pass


def test_live_loop_survives_malformed_frames(session: Session) -> None:
    enc = FrameEncoder()
    frames = [enc.encode(m) for m in session_messages(session)[:1500]]
    rng = np.random.default_rng(1)
    chunks: list[bytes] = []
    corrupt = 0
    for i, f in enumerate(frames):
        if i > 0 and i % 50 == 0:
            b = bytearray(f)
            b[int(rng.integers(8, len(b)))] ^= 0x5A
            chunks.append(bytes(b))
            corrupt += 1
        elif i > 0 and i % 77 == 0:
            chunks.append(f[: len(f) // 2])  # truncated
            corrupt += 1
        elif i > 0 and i % 91 == 0:
            chunks.append(f + f)  # duplicated
        else:
            chunks.append(f)
        if i % 33 == 0:
            chunks.append(bytes(rng.integers(0, 256, 40, dtype=np.uint8)))
    run = LiveRun(_ListSource(chunks), None, LiveProcessor(markers_online=False))
    while not run.source.finished:
        run.step(0.0)
    d = run.decoder.stats
    assert d.frames == len(frames) - corrupt
    assert d.malformed + 0 >= corrupt - 2  # a corruption can also hit the magic (garbage)
    assert d.out_of_order >= 1
    assert run.processor.state.imu_samples > 500 and run.processor.state.estimate is not None


def test_no_sample_dropped_at_ten_times_real_time(session: Session, tmp_path: Path) -> None:
    sess_dir = write_session(session, tmp_path / "s")
    procs: list[subprocess.Popen[bytes]] = []

    def on_line(line: str) -> None:
        m = re.search(r"listening on udp://127\.0\.0\.1:(\d+)", line)
        if m:
            to = f"udp://127.0.0.1:{m.group(1)}"
            cmd = [sys.executable, "-m", "sweepmap.live.replay", str(sess_dir), "--to", to]
            cmd += ["--speed", "10", "--delay", "0.5"]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL))

    import threading

    stop = threading.Event()
    n_imu = len(session.imu.time)

    def watch() -> None:
        while procs == [] or procs[0].poll() is None:
            time.sleep(0.05)
        time.sleep(0.5)
        stop.set()

    threading.Thread(target=watch, daemon=True).start()
    summary = run_live(
        "udp://127.0.0.1:0", duration_s=30, print_line=on_line, stop=stop, interactive=False,
        record=tmp_path / "r.swlog",
    )  # fmt: skip
    procs[0].wait(5)
    d = summary.decoder
    assert d.per_stream["imu"] == n_imu and summary.imu_samples == n_imu
    assert d.per_stream["detector"] == len(session.detector.time)  # type: ignore[union-attr]
    assert d.dropped == 0 and d.malformed == 0 and d.out_of_order == 0
    assert summary.acked["imu"] == n_imu - 1
    # every sample after the alignment got its estimate
    assert summary.estimates >= n_imu - 5.5 * 100


def test_online_filter_reconstructs_clipped_gyro_runs_as_the_offline_one() -> None:
    # GIVEN a session whose gyroscope clips at 0.9 rad/s in the sweeps (423 samples)
    import dataclasses

    from sweepmap.sim.faults import FaultSpec

    sc = load_scenario("pinpoint", seed=1, duration_s=20)
    sc = dataclasses.replace(sc, faults=(FaultSpec("gyroscope", "saturated", value=0.9),))
    clipped = simulate(sc)
    assert np.any(np.abs(clipped.imu.gyro_i) >= 0.9, axis=1).sum() > 300
    # WHEN it is fed to the online navigator (no markers: the unaided filter alone)
    nav = _feed(clipped, markers=False, speed=None).navigator
    assert nav is not None and nav.initialised
    traj = nav.trajectory(-np.inf, nav.t[nav.k_def])
    off = navigate(clipped, None, smooth=False).filtered
    k = len(traj.time)
    # THEN the definitive filter reconstructed the clipped runs before integrating them and
    # keeps the offline causal filter's error budget (read as clipped, it drifted 12 m)
    assert nav.repaired_samples > 300
    e_on = _rms_error(clipped, traj.time, traj.position_n, 6.0)
    e_off = _rms_error(clipped, off.time[:k], off.position_n[:k], 6.0)
    assert np.all(e_on <= 1.25 * e_off + 0.01), (e_on, e_off)
