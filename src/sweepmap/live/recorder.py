"""Crash-safe recording of everything received, and recovery of a recording as a session.

The log (``sweepmap-livelog/1``, docs/live.md) is append-only: an 8-byte file magic, then
records ``b"SWLR" | u32 length | u32 CRC-32 of the body | body``, the body being
``u8 kind | u64 receive time (time.time_ns) | the frame exactly as received``. Kinds:
0 an accepted frame, 1 a frame that passed its CRC but failed the sequence check
(duplicated or late), 2 a UTF-8 note (what the decoder complained about).

**Acknowledged as written.** A writer thread takes the queued records in batches, writes a
batch with one ``os.write`` and calls ``os.fsync`` on the file; when fsync returns, every
record of the batch (and of all earlier batches) is *acknowledged*: :attr:`Recorder.acked`
then holds, per stream, the highest sequence number of an accepted frame written so far.
A crash (SIGKILL, power loss once the disk honours fsync) can lose only records that were
not acknowledged; a torn last record is detected by its length and CRC and reported as the
truncated tail. The directory is fsync'ed once after the file is created so that the file
itself survives.
"""

from __future__ import annotations

import itertools
import os
import queue
import struct
import tempfile
import threading
import time
import zlib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np

from sweepmap.live import protocol as pr
from sweepmap.types import FloatArray, Session

FILE_MAGIC: Final = b"SWMLOG\x00\x01"
RECORD_MAGIC: Final = b"SWLR"
RECORD_HEAD: Final = struct.Struct("<4sII")
BODY_HEAD: Final = struct.Struct("<BQ")
KIND_FRAME: Final = 0
KIND_REJECTED: Final = 1
KIND_NOTE: Final = 2
_MAX_BODY: Final = BODY_HEAD.size + pr.HEADER_SIZE + pr.MAX_PAYLOAD + pr.CRC_SIZE


class RecorderError(ValueError):
    """The recording cannot be opened or recovered (names the file and the problem)."""


def encode_record(kind: int, received_unix_ns: int, data: bytes) -> bytes:
    """One log record (magic, length, CRC-32, body)."""
    body = BODY_HEAD.pack(kind, received_unix_ns) + data
    return RECORD_HEAD.pack(RECORD_MAGIC, len(body), zlib.crc32(body)) + body


@dataclass
class AckStats:
    """Durability figures of a recording.

    Attributes
    ----------
    records : int -- records acknowledged (written and fsync'ed).
    syncs : int -- fsync calls.
    lag_ms : deque of float -- per record, receipt (decoder) to fsync returned [ms], recent.
    """

    records: int = 0
    syncs: int = 0
    lag_ms: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))


class Recorder:
    """Append-only, fsync'ed log of received frames (a writer thread does the I/O).

    Parameters
    ----------
    path : str or Path
        The log file; refused when it exists and is not empty.
    sync_interval_s : float
        Longest time a record waits in the queue before its batch is written and fsync'ed
        (group commit): the bound of the acknowledgement lag besides the fsync itself.
    """

    def __init__(self, path: str | Path, sync_interval_s: float = 0.05) -> None:
        self.path = Path(path)
        self.sync_interval_s = sync_interval_s
        if self.path.exists() and self.path.stat().st_size > 0:
            raise RecorderError(f"{self.path}: exists and is not empty; record to a new file")
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as exc:
            raise RecorderError(f"{self.path}: cannot be created ({exc.strerror})") from None
        os.write(self._fd, FILE_MAGIC)
        os.fsync(self._fd)
        try:  # the file's directory entry must survive a crash too
            dfd = os.open(self.path.parent.resolve(), os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass
        self._queue: queue.SimpleQueue[tuple[bytes, str, int, int] | None] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._acked: dict[str, int] = {}
        self.stats = AckStats()
        self.error: str | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="sweepmap-recorder", daemon=True)
        self._thread.start()

    @property
    def acked(self) -> dict[str, int]:
        """Per stream, the highest sequence number of an accepted frame acknowledged."""
        with self._lock:
            return dict(self._acked)

    def write_frame(self, frame: pr.Frame, accepted: bool = True) -> None:
        """Queue a received frame (returns at once; the writer thread writes it)."""
        if self._closed:
            return
        rec = encode_record(KIND_FRAME if accepted else KIND_REJECTED, time.time_ns(), frame.raw)
        stream = frame.stream if accepted else ""
        self._queue.put((rec, stream, frame.seq, frame.received_ns))

    def write_note(self, text: str) -> None:
        """Queue a text note (e.g. a decoder message)."""
        if not self._closed:
            rec = encode_record(KIND_NOTE, time.time_ns(), text.encode()[:4000])
            self._queue.put((rec, "", 0, 0))

    def _run(self) -> None:
        done = False
        while not done:
            batch: list[tuple[bytes, str, int, int]] = []
            try:
                item = self._queue.get(timeout=self.sync_interval_s)
            except queue.Empty:
                continue
            deadline = time.perf_counter() + self.sync_interval_s
            while item is not None:
                batch.append(item)
                remaining = deadline - time.perf_counter()
                if remaining <= 0 or len(batch) >= 4096:
                    break
                try:
                    item = self._queue.get(timeout=remaining)
                except queue.Empty:
                    break
            if item is None:
                done = True
            if not batch:
                continue
            try:
                data = b"".join(b[0] for b in batch)
                view = memoryview(data)
                while view:
                    n = os.write(self._fd, view)
                    view = view[n:]
                os.fsync(self._fd)
            except OSError as exc:
                self.error = f"{self.path}: write failed ({exc.strerror}); recording stopped"
                return
            now = time.perf_counter_ns()
            with self._lock:
                for _, stream, seq, _ in batch:
                    if stream:
                        self._acked[stream] = seq
                self.stats.records += len(batch)
                self.stats.syncs += 1
            for _, stream, _, rx in batch:
                if stream and rx:
                    self.stats.lag_ms.append((now - rx) / 1e6)

    def close(self) -> None:
        """Write and fsync everything queued, then close the file."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        try:
            os.fsync(self._fd)
        except OSError:
            pass
        os.close(self._fd)


# -- recovery -------------------------------------------------------------------------------
@dataclass
class StreamReport:
    """What was recovered of one stream, and what is missing.

    Attributes
    ----------
    frames : int -- distinct sequence numbers recovered.
    first_seq, last_seq : int -- the range recovered (-1 when none).
    gaps : list of (int, int) -- ``(first missing seq, count)`` inside that range.
    duplicates : int -- frames recorded more than once (kept once).
    bad_payloads : int -- frames whose payload does not parse, or whose time or values are
        not finite (:func:`sweepmap.live.protocol.value_problem`): left out.
    time_reversals : int -- frames whose sample time is before that of the frame preceding
        them in sequence order: the samples are sorted by time.
    repeated_times : int -- frames whose sample time equals an earlier one's: the first is
        kept.
    """

    frames: int = 0
    first_seq: int = -1
    last_seq: int = -1
    gaps: list[tuple[int, int]] = field(default_factory=list)
    duplicates: int = 0
    bad_payloads: int = 0
    time_reversals: int = 0
    repeated_times: int = 0

    @property
    def missing(self) -> int:
        """Frames missing inside the recovered range."""
        return sum(n for _, n in self.gaps)


@dataclass
class RecoverReport:
    """What :func:`recover` found.

    Attributes
    ----------
    path : Path
    records : int -- complete records with a valid CRC.
    bad_records : int -- records whose CRC failed (skipped by resynchronising on the magic).
    bad_frames : int -- records whose frame failed its own CRC or header.
    truncated_tail_bytes : int -- bytes after the last complete record (a torn write).
    skipped_bytes : int -- bytes between records skipped while resynchronising.
    streams : dict of stream name -> StreamReport
    notes : int -- note records.
    """

    path: Path
    records: int = 0
    bad_records: int = 0
    bad_frames: int = 0
    truncated_tail_bytes: int = 0
    skipped_bytes: int = 0
    streams: dict[str, StreamReport] = field(default_factory=dict)
    notes: int = 0

    def lines(self) -> list[str]:
        """Human-readable summary, one item a line."""
        out = [
            f"{self.records} complete records recovered from {self.path}",
            f"lost: {self.truncated_tail_bytes} bytes of truncated tail, "
            f"{self.bad_records} bad records ({self.skipped_bytes} bytes skipped), "
            f"{self.bad_frames} bad frames",
        ]
        for name, s in self.streams.items():
            gaps = ", ".join(f"{n} from seq {a}" for a, n in s.gaps[:5])
            more = f" (+{len(s.gaps) - 5} more gaps)" if len(s.gaps) > 5 else ""
            out.append(
                f"{name}: {s.frames} frames, seq {s.first_seq}..{s.last_seq}, "
                f"{s.missing} missing"
                + (f" ({gaps}{more})" if s.gaps else "")
                + (f", {s.duplicates} duplicates" if s.duplicates else "")
                + (f", {s.bad_payloads} unparseable or not finite" if s.bad_payloads else "")
                + (
                    f", {s.time_reversals} back in time (sorted by time)"
                    if s.time_reversals
                    else ""
                )
                + (
                    f", {s.repeated_times} repeated times (first kept)"
                    if s.repeated_times
                    else ""
                )
            )
        return out


def parse_frame(raw: bytes) -> pr.Frame | None:
    """The frame of exactly ``raw`` (header, payload, CRC all valid), else None."""
    if len(raw) < pr.HEADER_SIZE + pr.CRC_SIZE:
        return None
    magic, version, mtype, _, length, seq, t, sent = pr.HEADER.unpack_from(raw, 0)
    if magic != pr.MAGIC or version != pr.VERSION or mtype not in pr.STREAM_NAMES:
        return None
    if len(raw) != pr.HEADER_SIZE + length + pr.CRC_SIZE:
        return None
    if zlib.crc32(raw[:-4]) != pr.CRC.unpack_from(raw, len(raw) - 4)[0]:
        return None
    if not pr.payload_length_ok(mtype, length):
        return None
    return pr.Frame(mtype, seq, t, sent, raw[pr.HEADER_SIZE : -4], raw)


def read_log(path: str | Path) -> tuple[list[tuple[int, int, pr.Frame]], RecoverReport]:
    """Every complete record of a log: ``[(kind, receive_unix_ns, frame)]`` and the report.

    Raises
    ------
    RecorderError
        The file is missing or is not a sweepmap live log.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise RecorderError(f"{p}: cannot be read ({exc.strerror})") from None
    if not data.startswith(FILE_MAGIC):
        raise RecorderError(f"{p}: not a sweepmap live log (no {FILE_MAGIC!r} file magic)")
    report = RecoverReport(p)
    out: list[tuple[int, int, pr.Frame]] = []
    pos = len(FILE_MAGIC)
    n = len(data)
    def skip_to_next(pos: int, torn_tail_ok: bool) -> int | None:
        """Resynchronise on the next record's magic; None at the end of the data. A damaged
        record with nothing after it is a torn tail (``torn_tail_ok``) or a bad record."""
        nxt = data.find(RECORD_MAGIC, pos + 1)
        if nxt < 0:
            report.bad_records += 0 if torn_tail_ok else 1
            report.truncated_tail_bytes += n - pos
            return None
        report.bad_records += 1
        report.skipped_bytes += nxt - pos
        return nxt

    while pos < n:
        if n - pos < RECORD_HEAD.size:
            report.truncated_tail_bytes += n - pos
            break
        magic, length, crc = RECORD_HEAD.unpack_from(data, pos)
        end = pos + RECORD_HEAD.size + length
        if magic != RECORD_MAGIC or length > _MAX_BODY or length < BODY_HEAD.size:
            nxt = skip_to_next(pos, torn_tail_ok=False)
        elif end > n:
            # a torn last record, unless a complete record follows (then it is a bad one)
            nxt = skip_to_next(pos, torn_tail_ok=True)
        elif zlib.crc32(data[pos + RECORD_HEAD.size : end]) != crc:
            # with nothing after it: a torn write of the tail
            nxt = skip_to_next(pos, torn_tail_ok=True)
        else:
            nxt = -1
        if nxt is None:
            break
        if nxt >= 0:
            pos = nxt
            continue
        body = data[pos + RECORD_HEAD.size : end]
        pos = end
        report.records += 1
        kind, rx = BODY_HEAD.unpack_from(body, 0)
        payload = body[BODY_HEAD.size :]
        if kind == KIND_NOTE:
            report.notes += 1
            continue
        frame = parse_frame(payload)
        if frame is None:
            report.bad_frames += 1
            continue
        out.append((kind, rx, frame))
    return out, report


def _gaps(seqs: list[int]) -> list[tuple[int, int]]:
    gaps = []
    for a, b in itertools.pairwise(seqs):
        if b - a > 1:
            gaps.append((a + 1, b - a - 1))
    return gaps


@dataclass(frozen=True)
class StreamsData:
    """The recovered samples, per stream, in time order (as :mod:`protocol` decodes them)."""

    hello: pr.Hello | None
    imu: list[pr.ImuSample]
    detector: list[tuple[float, complex, tuple[complex, ...]]]
    range: list[tuple[float, FloatArray]]


def collect(records: list[tuple[int, int, pr.Frame]], report: RecoverReport) -> StreamsData:
    """Deduplicate by sequence number, sort by time and parse the payloads of each stream."""
    by_stream: dict[int, dict[int, pr.Frame]] = {}
    for _, _, frame in records:
        seen = by_stream.setdefault(frame.msg_type, {})
        if frame.seq in seen:
            report.streams.setdefault(frame.stream, StreamReport()).duplicates += 1
            continue
        seen[frame.seq] = frame
    hello = None
    imu: list[pr.ImuSample] = []
    det: list[tuple[float, complex, tuple[complex, ...]]] = []
    rng: list[tuple[float, FloatArray]] = []
    for mtype, frames in sorted(by_stream.items()):
        name = pr.STREAM_NAMES[mtype]
        rep = report.streams.setdefault(name, StreamReport())
        seqs = sorted(frames)
        rep.frames = len(seqs)
        rep.first_seq, rep.last_seq = seqs[0], seqs[-1]
        rep.gaps = _gaps(seqs)
        times = []
        for s in seqs:
            f = frames[s]
            if pr.value_problem(f) is not None:
                rep.bad_payloads += 1
                continue
            if mtype != pr.MSG_HELLO:
                times.append(f.time)
            if mtype == pr.MSG_HELLO:
                if hello is None:
                    try:
                        hello = pr.Hello.parse(f.payload)
                    except ValueError:
                        rep.bad_payloads += 1
            elif mtype == pr.MSG_IMU:
                imu.append(pr.parse_imu(f))
            elif mtype == pr.MSG_DETECTOR:
                sig, car = pr.parse_detector(f)
                det.append((f.time, sig, car))
            else:
                rng.append((f.time, pr.parse_range(f)))
        t = np.asarray(times, float)
        rep.time_reversals = int(np.count_nonzero(np.diff(t) < 0))
        rep.repeated_times = int(np.count_nonzero(np.diff(np.sort(t)) == 0))
    imu.sort(key=lambda s: s.time)
    det.sort(key=lambda d: d[0])
    rng.sort(key=lambda r: r[0])
    return StreamsData(hello, imu, det, rng)


def _unique_times(times: list[float]) -> np.ndarray:
    """Indices keeping the first sample of each distinct time stamp (sorted input)."""
    t = np.asarray(times, float)
    if t.size == 0:
        return np.zeros(0, np.int64)
    keep = np.concatenate([[True], np.diff(t) > 0]) & np.isfinite(t)
    return np.flatnonzero(keep)


def streams_to_session(data: StreamsData) -> Session:
    """A :class:`~sweepmap.types.Session` from recovered (or live-buffered) streams.

    The configuration is parsed from the hello's session.toml and markers.toml by the
    session reader itself (through a temporary directory), so that a recovered session is
    read exactly as a written one.

    Raises
    ------
    RecorderError
        No hello message (the configuration is unknown) or no IMU sample.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from sweepmap.io.session import SessionError, read_session

    if data.hello is None:
        raise RecorderError(
            "the recording has no hello message, so the session configuration is unknown"
        )
    if len(data.imu) < 2:
        raise RecorderError(f"the recording holds {len(data.imu)} IMU samples; a session needs 2")
    with tempfile.TemporaryDirectory(prefix="sweepmap-recover-") as tmp:
        d = Path(tmp)
        (d / "session.toml").write_text(data.hello.session_toml)
        if data.hello.markers_toml.strip():
            (d / "markers.toml").write_text(data.hello.markers_toml)
        keep = _unique_times([s.time for s in data.imu])
        imu = [data.imu[i] for i in keep]
        cols: dict[str, np.ndarray] = {"time": np.array([s.time for s in imu])}
        acc = np.array([s.acc for s in imu])
        gyro = np.array([s.gyro for s in imu])
        for k, ax in enumerate("xyz"):
            cols[f"acc_{ax}"] = acc[:, k]
        for k, ax in enumerate("xyz"):
            cols[f"gyro_{ax}"] = gyro[:, k]
        if all(s.mag is not None for s in imu):
            mag = np.array([s.mag for s in imu])
            for k, ax in enumerate("xyz"):
                cols[f"mag_{ax}"] = mag[:, k]
        if all(s.temperature is not None for s in imu):
            cols["temperature"] = np.array([s.temperature for s in imu], float)
        pq.write_table(pa.table(cols), d / "imu.parquet")
        if data.detector:
            keep = _unique_times([x[0] for x in data.detector])
            rows = [data.detector[i] for i in keep]
            n_car = min(len(r[2]) for r in rows)
            dcols = {
                "time": np.array([r[0] for r in rows]),
                "re": np.array([r[1].real for r in rows]),
                "im": np.array([r[1].imag for r in rows]),
            }
            from sweepmap.conventions import carrier_columns

            for j, hz in enumerate(data.hello.carriers_hz[:n_car]):
                re_name, im_name = carrier_columns(hz)
                dcols[re_name] = np.array([r[2][j].real for r in rows])
                dcols[im_name] = np.array([r[2][j].imag for r in rows])
            pq.write_table(pa.table(dcols), d / "detector.parquet")
        if data.range:
            keep = _unique_times([x[0] for x in data.range])
            rows_r = [data.range[i] for i in keep]
            k = min(len(r[1]) for r in rows_r)
            rcols = {"time": np.array([r[0] for r in rows_r])}
            vals = np.array([r[1][:k] for r in rows_r])
            for j in range(k):
                rcols[f"range_{j}"] = vals[:, j]
            pq.write_table(pa.table(rcols), d / "range.parquet")
        try:
            return read_session(d)
        except SessionError as exc:
            raise RecorderError(
                f"the recovered streams do not make a valid session:\n{exc}"
            ) from None


def recover(path: str | Path, out: str | Path, overwrite: bool = False) -> RecoverReport:
    """Write every complete record of a live log as a session directory (session format).

    Parameters
    ----------
    path : str or Path
        The log written by :class:`Recorder` (possibly cut short by a crash).
    out : str or Path
        The session directory to write (:func:`sweepmap.io.session.write_session`).
    overwrite : bool
        Passed to ``write_session``.

    Returns
    -------
    RecoverReport
        What was recovered and what was lost (truncated tail, bad records, sequence gaps per
        stream).

    Raises
    ------
    RecorderError
        Not a live log, no hello message, or no IMU samples.
    """
    from sweepmap.io.session import write_session

    records, report = read_log(path)
    data = collect(records, report)
    session = streams_to_session(data)
    try:
        write_session(session, out, overwrite=overwrite)
    except (FileExistsError, ValueError) as exc:
        raise RecorderError(f"{out}: {exc}") from None
    return report
