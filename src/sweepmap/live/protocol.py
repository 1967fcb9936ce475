"""The live wire protocol (``sweepmap-live/1``, docs/live.md): frames, encoder and decoder.

A frame is a 32-byte little-endian header, a payload and a CRC-32::

    offset size  field
    0      4     magic b"SWMP"
    4      1     version (1)
    5      1     message type (MSG_HELLO, MSG_IMU, MSG_DETECTOR, MSG_RANGE)
    6      2     flags (0; reserved)
    8      4     payload length [bytes]
    12     4     sequence number, per message type, +1 per frame (mod 2^32)
    16     8     sample time [s], float64, the session's time base
    24     8     sender clock [ns], uint64 (time.time_ns at sending; 0 when unknown)
    32     L     payload
    32+L   4     CRC-32 (zlib.crc32, the IEEE 802.3 polynomial) of bytes 0 .. 32+L

The payloads are fixed float64 layouts (:data:`IMU_LAYOUTS`, detector ``re, im`` plus one
``re, im`` pair per extra carrier, range ``range_0 .. range_<K-1>``); the hello payload is
UTF-8 JSON carrying session.toml and markers.toml, so that a recording is self-contained.

:class:`Decoder` takes arbitrary byte chunks (serial, pty) or whole datagrams (UDP),
resynchronises on the magic after garbage, and counts and skips every malformed frame
(:class:`DecoderStats`) with a message; it never raises on its input.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from sweepmap.types import FloatArray

MAGIC: Final = b"SWMP"
VERSION: Final = 1
MSG_HELLO: Final = 0
MSG_IMU: Final = 1
MSG_DETECTOR: Final = 2
MSG_RANGE: Final = 3
#: message type -> stream name (session table)
STREAM_NAMES: Final = {
    MSG_HELLO: "hello",
    MSG_IMU: "imu",
    MSG_DETECTOR: "detector",
    MSG_RANGE: "range",
}
HEADER: Final = struct.Struct("<4sBBHIIdQ")
HEADER_SIZE: Final = HEADER.size  # 32
CRC: Final = struct.Struct("<I")
CRC_SIZE: Final = 4
#: largest payload accepted (a hello with a long markers.toml); larger lengths are garbage
MAX_PAYLOAD: Final = 65535
#: IMU payload length [bytes] -> (has magnetometer, has temperature); float64 acc (3),
#: gyro (3), then mag (3) when present, then temperature (1) when present
IMU_LAYOUTS: Final = {48: (False, False), 56: (False, True), 72: (True, False), 80: (True, True)}
MAX_CARRIERS: Final = 16
MAX_RANGE_SENSORS: Final = 16
_SEQ_MOD: Final = 1 << 32


class ProtocolError(ValueError):
    """A value that cannot be encoded (wrong shape, too long)."""


@dataclass(frozen=True)
class Frame:
    """One decoded frame.

    Attributes
    ----------
    msg_type : int -- ``MSG_*``.
    seq : int -- sequence number (per message type).
    time : float, s -- sample time (session time base).
    sent_ns : int -- the sender's clock at sending [ns], 0 when unknown.
    payload : bytes
    raw : bytes -- the whole frame as received (header, payload, CRC).
    received_ns : int -- the receiver's ``time.perf_counter_ns`` when the decoder got its bytes.
    """

    msg_type: int
    seq: int
    time: float
    sent_ns: int
    payload: bytes
    raw: bytes
    received_ns: int = 0

    @property
    def stream(self) -> str:
        """Stream name (``imu``, ``detector``, ``range``, ``hello``)."""
        return STREAM_NAMES.get(self.msg_type, f"type{self.msg_type}")


def _check_vector(name: str, values: object, n: int | None = None) -> FloatArray:
    arr = np.asarray(values, dtype="<f8").ravel()
    if n is not None and arr.size != n:
        raise ProtocolError(f"{name} must have {n} values, not {arr.size}")
    return arr


def encode_frame(msg_type: int, seq: int, time: float, payload: bytes, sent_ns: int = 0) -> bytes:
    """A whole frame (header, payload, CRC-32) for ``payload``.

    Raises
    ------
    ProtocolError
        Unknown message type or a payload longer than :data:`MAX_PAYLOAD`.
    """
    if msg_type not in STREAM_NAMES:
        raise ProtocolError(f"unknown message type {msg_type}")
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    head = HEADER.pack(
        MAGIC, VERSION, msg_type, 0, len(payload), seq % _SEQ_MOD, float(time), sent_ns
    )
    body = head + payload
    return body + CRC.pack(zlib.crc32(body))


def imu_payload(
    acc: object, gyro: object, mag: object | None = None, temperature: float | None = None
) -> bytes:
    """IMU payload: acc (3) m/s^2, gyro (3) rad/s, [mag (3) uT], [temperature degC]."""
    parts = [_check_vector("acc", acc, 3), _check_vector("gyro", gyro, 3)]
    if mag is not None:
        parts.append(_check_vector("mag", mag, 3))
    if temperature is not None:
        parts.append(np.array([temperature], "<f8"))
    return np.concatenate(parts).astype("<f8").tobytes()


def detector_payload(signal: complex, carriers: tuple[complex, ...] = ()) -> bytes:
    """Detector payload: re, im [V], then one re, im pair per extra carrier (hello order)."""
    if len(carriers) > MAX_CARRIERS:
        raise ProtocolError(f"at most {MAX_CARRIERS} extra carriers, not {len(carriers)}")
    vals = [signal.real, signal.imag]
    for c in carriers:
        vals += [c.real, c.imag]
    return np.asarray(vals, "<f8").tobytes()


def range_payload(ranges: object) -> bytes:
    """Range payload: ``range_0 .. range_<K-1>`` [m], NaN = no return."""
    arr = _check_vector("ranges", ranges)
    if not 1 <= arr.size <= MAX_RANGE_SENSORS:
        raise ProtocolError(f"1 to {MAX_RANGE_SENSORS} range values, not {arr.size}")
    return arr.tobytes()


@dataclass(frozen=True)
class Hello:
    """The session description sent first (and repeated): what makes a recording a session.

    Attributes
    ----------
    session_toml : str -- the text of session.toml.
    markers_toml : str -- the text of markers.toml ("" when none).
    carriers_hz : tuple of float -- the extra carriers of the detector payload, in order.
    """

    session_toml: str
    markers_toml: str = ""
    carriers_hz: tuple[float, ...] = ()

    def payload(self) -> bytes:
        """UTF-8 JSON payload."""
        doc = {
            "format": "sweepmap-live/1",
            "session_toml": self.session_toml,
            "markers_toml": self.markers_toml,
            "carriers_hz": list(self.carriers_hz),
        }
        data = json.dumps(doc).encode()
        if len(data) > MAX_PAYLOAD:
            raise ProtocolError(f"hello of {len(data)} bytes exceeds {MAX_PAYLOAD}")
        return data

    @classmethod
    def parse(cls, payload: bytes) -> Hello:
        """Parse a hello payload (ValueError naming the problem when it is not one)."""
        try:
            doc = json.loads(payload.decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"hello payload is not UTF-8 JSON: {exc}") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("session_toml"), str):
            raise ValueError("hello payload has no 'session_toml' text")
        carriers = doc.get("carriers_hz", [])
        if not isinstance(carriers, list) or not all(
            isinstance(c, int | float)
            and not isinstance(c, bool)
            and math.isfinite(c)
            and 0.5 <= c < 2**53
            for c in carriers
        ):
            raise ValueError("hello 'carriers_hz' must be a list of positive finite frequencies")
        if len({round(c) for c in carriers}) != len(carriers):
            # the session's columns are re_<hz>, im_<hz> in whole Hz: they must not collide
            raise ValueError("hello 'carriers_hz' must differ in whole Hz")
        markers = doc.get("markers_toml", "")
        if not isinstance(markers, str):
            raise ValueError("hello 'markers_toml' must be text")
        return cls(doc["session_toml"], markers, tuple(float(c) for c in carriers))


@dataclass(frozen=True)
class ImuSample:
    """A decoded IMU sample (IMU axes, as sent)."""

    time: float
    acc: FloatArray
    gyro: FloatArray
    mag: FloatArray | None
    temperature: float | None


def parse_imu(frame: Frame) -> ImuSample:
    """The IMU sample of a frame whose payload length the decoder has checked."""
    has_mag, has_temp = IMU_LAYOUTS[len(frame.payload)]
    v = np.frombuffer(frame.payload, "<f8")
    mag = v[6:9].copy() if has_mag else None
    temp = float(v[-1]) if has_temp else None
    return ImuSample(frame.time, v[0:3].copy(), v[3:6].copy(), mag, temp)


def parse_detector(frame: Frame) -> tuple[complex, tuple[complex, ...]]:
    """``(signal, carriers)`` of a detector frame."""
    v = np.frombuffer(frame.payload, "<f8")
    sig = complex(v[0], v[1])
    return sig, tuple(complex(v[i], v[i + 1]) for i in range(2, len(v), 2))


def parse_range(frame: Frame) -> FloatArray:
    """The (K,) ranges of a range frame."""
    return np.frombuffer(frame.payload, "<f8").copy()


def value_problem(frame: Frame) -> str | None:
    """Why a data frame's numbers are unusable (None when they are fine).

    The sample time must be finite, and so must every IMU and detector value; a range may be
    NaN (no return) but not infinite (docs/session-format.md). The hello is checked by
    :meth:`Hello.parse`.
    """
    if frame.msg_type == MSG_HELLO:
        return None
    if not math.isfinite(frame.time):
        return f"sample time {frame.time!r} is not finite"
    # struct and math, not numpy: a few floats per frame, and this runs on every frame
    values = struct.unpack(f"<{len(frame.payload) // 8}d", frame.payload)
    if all(map(math.isfinite, values)):
        return None
    for k, x in enumerate(values):
        if math.isinf(x) or (math.isnan(x) and frame.msg_type != MSG_RANGE):
            return f"value {x!r} at payload position {k} is not usable"
    return None  # NaN ranges only: no return


def payload_length_ok(msg_type: int, length: int) -> bool:
    """Whether ``length`` is a valid payload length for ``msg_type``."""
    if msg_type == MSG_IMU:
        return length in IMU_LAYOUTS
    if msg_type == MSG_DETECTOR:
        return length % 16 == 0 and 16 <= length <= 16 * (1 + MAX_CARRIERS)
    if msg_type == MSG_RANGE:
        return length % 8 == 0 and 8 <= length <= 8 * MAX_RANGE_SENSORS
    if msg_type == MSG_HELLO:
        return 2 <= length <= MAX_PAYLOAD
    return False


@dataclass
class DecoderStats:
    """What the decoder saw. Every malformed frame is counted in exactly one bucket.

    Attributes
    ----------
    frames : int -- frames accepted (passed CRC and the sequence check).
    per_stream : dict -- accepted frames per stream name.
    bad_crc : int -- CRC-32 mismatch (corrupted bytes).
    truncated : int -- a frame cut short (by the next frame's magic, the end of a datagram or
        the end of the stream).
    wrong_length : int -- a payload length that is not valid for the message type, or a
        datagram longer than its frame.
    unknown_type : int -- a message type or version this decoder does not know.
    bad_value : int -- a frame whose CRC is valid but whose sample time or values are not
        finite (a range may be NaN: no return); see :func:`value_problem`.
    out_of_order : int -- a sequence number at or before the last accepted one of its stream
        (a duplicate or a late frame): skipped.
    dropped : int -- frames missing between accepted sequence numbers (gaps), all streams.
    dropped_per_stream : dict -- the same per stream.
    garbage_bytes : int -- bytes skipped while searching for the magic.
    """

    frames: int = 0
    per_stream: dict[str, int] = field(default_factory=dict)
    bad_crc: int = 0
    truncated: int = 0
    wrong_length: int = 0
    unknown_type: int = 0
    bad_value: int = 0
    out_of_order: int = 0
    dropped: int = 0
    dropped_per_stream: dict[str, int] = field(default_factory=dict)
    garbage_bytes: int = 0

    @property
    def malformed(self) -> int:
        """Frames skipped as malformed (CRC, truncated, length, type, values)."""
        return (
            self.bad_crc + self.truncated + self.wrong_length + self.unknown_type + self.bad_value
        )


class Decoder:
    """Incremental frame decoder for streams (:meth:`feed`) and datagrams (:meth:`feed_datagram`).

    Parameters
    ----------
    on_message : callable(str), optional
        Called with a one-line message for each problem (also kept in ``messages``).
    clock : callable() -> int, optional
        The receive clock [ns] stamped on each frame (default ``time.perf_counter_ns``).

    Notes
    -----
    Sequence numbers are checked per message type: the first frame of a type is accepted
    whatever its number; a later frame must be ahead of the last accepted one (mod 2^32,
    within 2^31), a jump of more than one counts the missing frames as dropped, and a frame at
    or behind it is skipped as out of order. A frame whose CRC fails is skipped by searching
    for the next magic from the byte after its own: a corrupted length field cannot make the
    decoder skip good frames that follow.
    """

    def __init__(
        self,
        on_message: Callable[[str], None] | None = None,
        clock: Callable[[], int] | None = None,
    ) -> None:
        import time as _time

        self.stats = DecoderStats()
        self.messages: deque[str] = deque(maxlen=200)
        self._on_message = on_message
        self._clock = clock or _time.perf_counter_ns
        self._buf = bytearray()
        self._last_seq: dict[int, int] = {}
        #: frames that passed the CRC but failed the sequence check (kept for the recorder)
        self.rejected: list[Frame] = []

    # -- reporting ---------------------------------------------------------------------------
    def _say(self, text: str) -> None:
        self.messages.append(text)
        if self._on_message is not None:
            try:
                self._on_message(text)
            except Exception:  # a broken display must not stop decoding
                pass

    # -- public ------------------------------------------------------------------------------
    def feed(self, data: bytes) -> list[Frame]:
        """Frames completed by a chunk of a byte stream (any split of the stream)."""
        self._buf += data
        return self._parse(self._clock(), final=False)

    def feed_datagram(self, data: bytes) -> list[Frame]:
        """Frames of one whole datagram (one or more frames; leftovers are truncated)."""
        saved = self._buf
        self._buf = bytearray(data)
        try:
            return self._parse(self._clock(), final=True)
        finally:
            self._buf = saved

    def close(self) -> list[Frame]:
        """End of the stream: what is left in the buffer is a truncated frame."""
        return self._parse(self._clock(), final=True)

    # -- parsing -----------------------------------------------------------------------------
    def _skip_to_magic(self, start: int) -> bool:
        """Drop bytes before the next magic at or after ``start``; False when none."""
        pos = self._buf.find(MAGIC, start)
        if pos < 0:
            # keep a tail that may be the beginning of a magic
            keep = len(MAGIC) - 1
            drop = max(0, len(self._buf) - keep)
            tail = bytes(self._buf[drop:])
            while tail and not MAGIC.startswith(tail):
                tail = tail[1:]
                drop += 1
            self._garbage(drop)
            del self._buf[:drop]
            return False
        self._garbage(pos)
        del self._buf[:pos]
        return True

    def _garbage(self, n: int) -> None:
        if n > 0:
            self.stats.garbage_bytes += n
            self._say(f"skipped {n} bytes of garbage before a frame magic")

    def _parse(self, now: int, final: bool) -> list[Frame]:
        out: list[Frame] = []
        buf = self._buf
        while True:
            if not self._skip_to_magic(0):
                break
            buf = self._buf
            if len(buf) < HEADER_SIZE:
                break
            _, version, mtype, _, length, seq, t, sent = HEADER.unpack_from(buf, 0)
            next_magic = buf.find(MAGIC, 1, HEADER_SIZE)
            if next_magic > 0:
                self.stats.truncated += 1
                self._say(f"truncated frame ({next_magic} bytes, cut inside its header)")
                del buf[:next_magic]
                continue
            if version != VERSION or mtype not in STREAM_NAMES:
                # the rest of the frame cannot be trusted to have a meaningful length
                known = version == VERSION
                self.stats.unknown_type += 1
                what = f"message type {mtype}" if known else f"protocol version {version}"
                self._say(f"skipped a frame of unknown {what}")
                if known and length <= MAX_PAYLOAD and len(buf) >= HEADER_SIZE + length + 4:
                    total = HEADER_SIZE + length + CRC_SIZE
                    if zlib.crc32(buf[: total - CRC_SIZE]) == CRC.unpack_from(buf, total - 4)[0]:
                        del buf[:total]
                        continue
                del buf[:1]
                continue
            if not payload_length_ok(mtype, length):
                self.stats.wrong_length += 1
                self._say(
                    f"skipped a {STREAM_NAMES[mtype]} frame with a wrong payload length "
                    f"({length} bytes)"
                )
                del buf[:1]
                continue
            total = HEADER_SIZE + length + CRC_SIZE
            if len(buf) < total:
                # a magic inside the pending part: this frame was cut short by the next one
                inner = buf.find(MAGIC, 1)
                if inner > 0 and len(buf) - inner >= HEADER_SIZE and self._plausible(inner):
                    self.stats.truncated += 1
                    self._say(
                        f"truncated {STREAM_NAMES[mtype]} frame seq {seq} "
                        f"({inner} of {total} bytes)"
                    )
                    del buf[:inner]
                    continue
                break
            crc = CRC.unpack_from(buf, total - CRC_SIZE)[0]
            if zlib.crc32(buf[: total - CRC_SIZE]) != crc:
                inner = buf.find(MAGIC, 1, total)
                if inner > 0 and self._plausible(inner):
                    self.stats.truncated += 1
                    self._say(
                        f"truncated {STREAM_NAMES[mtype]} frame seq {seq} "
                        f"({inner} of {total} bytes)"
                    )
                    del buf[:inner]
                else:
                    self.stats.bad_crc += 1
                    self._say(f"bad CRC in a {STREAM_NAMES[mtype]} frame (seq {seq}): skipped")
                    del buf[:1]
                continue
            raw = bytes(buf[:total])
            del buf[:total]
            frame = Frame(mtype, seq, t, sent, raw[HEADER_SIZE : total - CRC_SIZE], raw, now)
            problem = value_problem(frame)
            if problem is not None:
                self.stats.bad_value += 1
                self._say(f"skipped a {STREAM_NAMES[mtype]} frame seq {seq}: {problem}")
                continue
            if self._sequence_ok(frame):
                out.append(frame)
        if final and self._buf:
            n = len(self._buf)
            if self._buf.startswith(MAGIC[: min(n, 4)]):
                self.stats.truncated += 1
                self._say(f"truncated frame at the end of the input ({n} bytes)")
            else:
                self._garbage(n)
            del self._buf[:]
        return out

    def _plausible(self, pos: int) -> bool:
        """A header at ``pos`` with a known version, type and valid length."""
        if len(self._buf) - pos < HEADER_SIZE:
            return True  # cannot tell yet; a magic is evidence enough
        _, version, mtype, _, length, _, t, _ = HEADER.unpack_from(self._buf, pos)
        return version == VERSION and payload_length_ok(mtype, length) and math.isfinite(t)

    def _sequence_ok(self, frame: Frame) -> bool:
        name = frame.stream
        last = self._last_seq.get(frame.msg_type)
        if last is not None:
            ahead = (frame.seq - last) % _SEQ_MOD
            if ahead == 0 or ahead >= _SEQ_MOD // 2:
                self.stats.out_of_order += 1
                kind = "duplicated" if ahead == 0 else "out-of-order"
                self._say(f"{kind} {name} frame seq {frame.seq} (last accepted {last}): skipped")
                if len(self.rejected) < 100_000:
                    self.rejected.append(frame)
                return False
            if ahead > 1:
                self.stats.dropped += ahead - 1
                self.stats.dropped_per_stream[name] = (
                    self.stats.dropped_per_stream.get(name, 0) + ahead - 1
                )
                self._say(f"{ahead - 1} {name} frames missing before seq {frame.seq}")
        self._last_seq[frame.msg_type] = frame.seq
        self.stats.frames += 1
        self.stats.per_stream[name] = self.stats.per_stream.get(name, 0) + 1
        return True
