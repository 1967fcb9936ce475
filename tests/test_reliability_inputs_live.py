"""Fuzzing the live inputs (issue 10, "readers"): protocol frames and the recorder's log.

Frames: random headers with a valid CRC (wrong version, unknown type, huge length fields),
NaN and inf in the sample time and in the payloads, sequence numbers and times that go
backwards or wrap. The decoder never raises, counts every skipped frame in exactly one bucket
of ``DecoderStats``, and every frame it accepts has a finite time and usable values
(``protocol.value_problem``). The log: cut at every byte, bits flipped anywhere, the hello
damaged; ``read_log`` keeps exactly the intact records and ``recover`` gives a valid session
or a ``RecorderError`` naming the problem.
"""

from __future__ import annotations

import itertools
import json
import math
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sweepmap.io.session import read_session
from sweepmap.live import protocol as pr
from sweepmap.live.recorder import (
    FILE_MAGIC,
    KIND_FRAME,
    KIND_NOTE,
    RecorderError,
    RecoverReport,
    collect,
    encode_record,
    read_log,
    recover,
    streams_to_session,
)
from test_reliability_inputs_toml import FUZZ, assert_valid_session

SESSION_TOML = (
    'format = "sweepmap-session/1"\nkind = "survey"\n\n'
    "[[range_sensor]]\nposition_m = [0.1, 0.0, 0.05]\ndirection = [0.0, 0.0, -1.0]\n"
)
MARKERS_TOML = (
    '[[marker]]\nid = "M1"\ncode = "FeAlFeAl"\npitch_m = 0.05\neasting = 0.0\nnorthing = 0.0\n'
)


def _imu(seq: int, t: float, acc: tuple[float, float, float] = (0.0, 0.0, 9.81)) -> bytes:
    return pr.encode_frame(pr.MSG_IMU, seq, t, pr.imu_payload(acc, [0.001, 0.0, -0.002]))


def _frames(n_imu: int = 40) -> list[bytes]:
    """A hello, then IMU at 100 Hz, detector and range at 50 Hz, interleaved in time."""
    hello = pr.Hello(SESSION_TOML, MARKERS_TOML, (4085.0,))
    out = [pr.encode_frame(pr.MSG_HELLO, 0, 0.0, hello.payload())]
    for i in range(n_imu):
        t = 0.01 * i
        out.append(_imu(i, t, (0.001 * i, 0.0, 9.81)))
        if i % 2 == 0:
            det = pr.detector_payload(complex(1e-3 * i, -1e-4), (0.5j,))
            out.append(pr.encode_frame(pr.MSG_DETECTOR, i // 2, t, det))
            out.append(pr.encode_frame(pr.MSG_RANGE, i // 2, t, pr.range_payload([0.1 + i * 1e-3])))
    return out


def _log(frames: list[bytes]) -> bytes:
    t0 = 1_750_000_000 * 10**9
    records = [encode_record(KIND_FRAME, t0 + k, f) for k, f in enumerate(frames)]
    records.insert(3, encode_record(KIND_NOTE, 0, b"a decoder note"))
    return FILE_MAGIC + b"".join(records)


def _frame(msg_type: int, seq: int, t: float, payload: bytes, version: int = 1,
           length: int | None = None) -> bytes:  # fmt: skip
    """A frame with a valid CRC whatever its header says."""
    n = len(payload) if length is None else length
    body = pr.HEADER.pack(pr.MAGIC, version, msg_type, 0, n, seq, t, 0) + payload
    return body + pr.CRC.pack(zlib.crc32(body))


def _decode(stream: bytes, chunk: int = 53) -> tuple[list[pr.Frame], pr.Decoder]:
    dec = pr.Decoder()
    got: list[pr.Frame] = []
    for k in range(0, len(stream), chunk):
        got += dec.feed(stream[k : k + chunk])
    return got + dec.close(), dec


def _assert_usable(frames: list[pr.Frame]) -> None:
    for f in frames:
        assert pr.value_problem(f) is None
        if f.msg_type != pr.MSG_HELLO:
            assert math.isfinite(f.time)
        assert pr.payload_length_ok(f.msg_type, len(f.payload))


# -- frames -----------------------------------------------------------------------------------
SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -0.0, 5e-324]
values = st.one_of(st.floats(-1e3, 1e3), st.sampled_from(SPECIAL))


@FUZZ
@given(
    bad=st.lists(
        st.tuples(
            st.sampled_from([pr.MSG_IMU, pr.MSG_DETECTOR, pr.MSG_RANGE]),
            values,  # sample time
            st.lists(values, min_size=1, max_size=10),  # payload values
        ),
        min_size=1,
        max_size=5,
    ),
    where=st.integers(0, 60),
)
def test_frames_with_nan_and_inf_are_skipped_and_counted(
    bad: list[tuple[int, float, list[float]]], where: int
) -> None:
    """Valid-CRC frames holding NaN or inf (in the time or the values) inserted into a good
    stream: each is either usable, or skipped and counted (bad_value, or wrong_length for a
    payload no layout has); the good frames all arrive."""
    good = _frames()
    crafted = [
        _frame(mtype, 10_000 + k, t, np.asarray(vals, "<f8").tobytes())
        for k, (mtype, t, vals) in enumerate(bad)
    ]
    where = min(where, len(good))
    got, dec = _decode(b"".join(good[:where] + crafted + good[where:]))
    _assert_usable(got)
    good_raw = set(good)
    assert good_raw <= {f.raw for f in got} | set(f.raw for f in dec.rejected)
    s = dec.stats
    n_extra = len(got) + len(dec.rejected) - len(good)
    assert n_extra + s.bad_value + s.wrong_length == len(crafted)
    # a wrong length is skipped by a byte-wise magic search: its bytes count as garbage
    assert s.bad_crc == s.truncated == s.unknown_type == 0


@pytest.mark.parametrize(
    ("frame", "bucket"),
    [
        (_frame(pr.MSG_IMU, 5, math.nan, bytes(48)), "bad_value"),
        (_frame(pr.MSG_IMU, 5, 0.1, np.full(6, np.inf).tobytes()), "bad_value"),
        (_frame(pr.MSG_DETECTOR, 5, 0.1, np.array([np.nan, 0.0]).tobytes()), "bad_value"),
        (_frame(pr.MSG_RANGE, 5, 0.1, np.array([np.inf]).tobytes()), "bad_value"),
        (_frame(pr.MSG_IMU, 5, 0.1, bytes(48), version=2), "unknown_type"),
        (_frame(9, 5, 0.1, bytes(16)), "unknown_type"),
        (_frame(pr.MSG_IMU, 5, 0.1, bytes(48), length=0xFFFFFFFF), "wrong_length"),
        (_frame(pr.MSG_HELLO, 5, 0.1, b"{", length=70_000), "wrong_length"),
        (_frame(pr.MSG_RANGE, 5, 0.1, bytes(8 * 17)), "wrong_length"),
    ],
)
def test_each_bad_frame_has_its_bucket(frame: bytes, bucket: str) -> None:
    good = _frames(6)
    got, dec = _decode(b"".join([*good[:3], frame, *good[3:]]))
    assert [f.raw for f in got] == good
    counts = {k: getattr(dec.stats, k) for k in ("bad_value", "unknown_type", "wrong_length",
                                                 "bad_crc", "truncated")}  # fmt: skip
    assert counts == {k: int(k == bucket) for k in counts}
    assert dec.stats.malformed == 1 and dec.messages


def test_a_range_may_be_nan_but_not_inf() -> None:
    """NaN is "no return" (docs/live.md); inf is not a distance."""
    nan = _frame(pr.MSG_RANGE, 0, 0.1, np.array([np.nan, 0.2]).tobytes())
    inf = _frame(pr.MSG_RANGE, 1, 0.2, np.array([0.2, -np.inf]).tobytes())
    got, dec = _decode(nan + inf)
    assert [f.raw for f in got] == [nan] and dec.stats.bad_value == 1


@FUZZ
@given(
    seqs=st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=30),
    times=st.lists(st.floats(-1e6, 1e6), min_size=30, max_size=30),
)
def test_sequence_numbers_in_any_order(seqs: list[int], times: list[float]) -> None:
    """Non-monotonic, duplicated and wrapping sequence numbers, and times in any order: the
    accepted sequence numbers always go forward (mod 2^32, within 2^31), every frame is
    accepted or counted as out of order, and nothing raises."""
    stream = b"".join(_imu(s, times[k]) for k, s in enumerate(seqs))
    got, dec = _decode(stream)
    _assert_usable(got)
    assert len(got) + dec.stats.out_of_order == len(seqs)
    for a, b in itertools.pairwise(got):
        assert 0 < (b.seq - a.seq) % 2**32 < 2**31


# -- the hello --------------------------------------------------------------------------------
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=5)),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner,
                                                                 max_size=3),
    max_leaves=8,
)  # fmt: skip


@FUZZ
@given(
    doc=st.fixed_dictionaries(
        {},
        optional={
            "session_toml": st.one_of(st.just(SESSION_TOML), json_values),
            "markers_toml": json_values,
            "carriers_hz": st.one_of(
                st.lists(st.one_of(st.floats(), st.integers(-5, 10**20), st.booleans()),
                         max_size=3),
                json_values,
            ),
        },
    ),
)  # fmt: skip
def test_hello_payloads(doc: dict[str, object]) -> None:
    """A hello is a ValueError naming the problem, or a Hello with text and positive,
    finite, distinct whole-Hz carriers."""
    payload = json.dumps(doc).encode()
    try:
        hello = pr.Hello.parse(payload)
    except ValueError as exc:
        assert "hello" in str(exc)
        return
    assert isinstance(hello.session_toml, str) and isinstance(hello.markers_toml, str)
    assert all(math.isfinite(c) and c > 0 for c in hello.carriers_hz)
    assert len({round(c) for c in hello.carriers_hz}) == len(hello.carriers_hz)


@pytest.mark.parametrize(
    "carriers",
    [[float("nan")], [float("inf")], [-4000.0], [True], [4000.2, 4000.4], ["4000"], 4000.0],
)
def test_bad_hello_carriers_are_refused(carriers: object) -> None:
    payload = json.dumps({"session_toml": SESSION_TOML, "carriers_hz": carriers}).encode()
    with pytest.raises(ValueError, match="carriers_hz"):
        pr.Hello.parse(payload)


# -- the log ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def log_bytes() -> bytes:
    """A log of 26 records: a hello, a note, 8 IMU, 4 detector and 4 range frames... (2.3 kB)."""
    return _log(_frames(8))


def test_log_cut_at_every_byte(log_bytes: bytes, tmp_path: Path) -> None:
    """A log cut at any byte (a crash mid-write) keeps exactly the complete records before the
    cut and calls the rest the truncated tail -- never a bad record, never an exception."""
    full, _ = read_log(_write(tmp_path / "full.swlog", log_bytes))
    ends = []  # byte offset where each record ends
    pos = len(FILE_MAGIC)
    while pos < len(log_bytes):
        _, length, _ = struct.unpack_from("<4sII", log_bytes, pos)
        pos += 12 + length
        ends.append(pos)
    path = tmp_path / "cut.swlog"
    for cut in range(len(FILE_MAGIC), len(log_bytes)):
        records, report = read_log(_write(path, log_bytes[:cut]))
        complete = sum(e <= cut for e in ends)
        assert report.records == complete
        assert [r[2].raw for r in records] == [r[2].raw for r in full][: len(records)]
        assert report.bad_records == 0 and report.bad_frames == 0
        assert report.truncated_tail_bytes == cut - (ends[complete - 1] if complete else 8)
    for cut in range(0, len(FILE_MAGIC)):
        with pytest.raises(RecorderError, match="not a sweepmap live log"):
            read_log(_write(path, log_bytes[:cut]))


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@FUZZ
@given(flips=st.lists(st.tuples(st.integers(8, 10**6), st.integers(0, 7)), min_size=1,
                      max_size=4))  # fmt: skip
def test_log_with_flipped_bits(
    log_bytes: bytes, tmp_path_factory: pytest.TempPathFactory, flips: list[tuple[int, int]]
) -> None:
    """Bits flipped anywhere after the file magic: every record read back is one that was
    written (the CRCs see to it), each flip loses at most the records it hits plus one torn
    tail, and recovery gives a valid session or a RecorderError naming the problem."""
    data = bytearray(log_bytes)
    for pos, bit in flips:
        data[8 + pos % (len(data) - 8)] ^= 1 << bit
    d = tmp_path_factory.mktemp("flip")
    path = _write(d / "x.swlog", bytes(data))
    full, _ = read_log(_write(d / "full.swlog", log_bytes))
    records, _ = read_log(path)
    written = {r[2].raw for r in full}
    assert all(r[2].raw in written for r in records)
    assert len(records) >= len(full) - 2 * len(flips)
    _recover_outcome(path, d / "out")


def _recover_outcome(log: Path, out: Path) -> None:
    try:
        recover(log, out)
    except RecorderError as exc:
        assert str(exc)
        return
    assert_valid_session(read_session(out))


@pytest.mark.parametrize(
    ("damage", "words"),
    [
        (lambda fr: fr[1:], "no hello"),
        (lambda fr: [fr[0], fr[1]], "1 IMU samples"),
        (lambda fr: [pr.encode_frame(pr.MSG_HELLO, 0, 0.0, pr.Hello("kind = 3").payload()),
                     *fr[1:]], "not make a valid session"),
        (lambda fr: [pr.encode_frame(pr.MSG_HELLO, 0, 0.0, b'{"session_toml": 5}'), *fr[1:]],
         "no hello"),
    ],
)  # fmt: skip
def test_recover_names_what_is_missing(tmp_path: Path, damage: object, words: str) -> None:
    frames = damage(_frames())  # type: ignore[operator]
    with pytest.raises(RecorderError, match=words):
        recover(_write(tmp_path / "x.swlog", _log(frames)), tmp_path / "out")


def test_recovery_skips_non_finite_and_reports_time_disorder(tmp_path: Path) -> None:
    """Frames with a NaN time or inf values (written by a decoder that let them through) are
    left out and counted; times that go backwards are sorted and repeated times keep the
    first sample -- each repair counted in the report."""
    frames = _frames(20)
    extra = [
        _frame(pr.MSG_IMU, 100, math.nan, bytes(48)),
        _frame(pr.MSG_IMU, 101, 0.3, np.r_[np.inf, np.zeros(5)].tobytes()),
        _imu(102, 0.055),  # back in time, between two samples
        _imu(103, 0.19),  # the same time as seq 19
    ]
    log = _write(tmp_path / "x.swlog", _log(frames + extra))
    report = recover(log, tmp_path / "out")
    imu = report.streams["imu"]
    assert imu.bad_payloads == 2 and imu.time_reversals >= 1 and imu.repeated_times == 1
    s = read_session(tmp_path / "out")
    assert_valid_session(s)
    np.testing.assert_allclose(
        s.imu.time, np.sort(np.r_[np.arange(20) * 0.01, 0.055]), rtol=0, atol=1e-15
    )
    assert any("back in time" in line and "repeated" in line for line in report.lines())


def test_streams_to_session_refuses_a_bad_configuration() -> None:
    """A hello whose session.toml is not a session's: the session reader's findings, as a
    RecorderError."""
    records, report = read_log_from(_frames(), SESSION_TOML.replace("survey", "surveyy"))
    data = collect(records, report)
    with pytest.raises(RecorderError, match=r"kind"):
        streams_to_session(data)


def read_log_from(
    frames: list[bytes], session_toml: str
) -> tuple[list[tuple[int, int, pr.Frame]], RecoverReport]:
    hello = pr.encode_frame(pr.MSG_HELLO, 0, 0.0, pr.Hello(session_toml).payload())
    out = []
    for raw in [hello, *frames[1:]]:
        dec = pr.Decoder()
        (f,) = dec.feed_datagram(raw)
        out.append((KIND_FRAME, 0, f))
    return out, RecoverReport(Path("x"))
