"""Fuzzing the readers of files users feed back (issue 10, "readers"): targets.csv
(``targets.output.read_targets``), maps.nc (``imaging.output.read_maps``), multi-tone
recordings (``multitone.recording.read_recording``), plain tables (``io.importer``) and ROS 2
bags (``io.rosbag``).

Each reader either returns an object that satisfies its type's invariants -- and, where the
file carries checksums (maps.nc, Parquet, bags), exactly what was written -- or raises its
module's error naming the file. Cut files, flipped bits, junk cells, ragged rows, wrong JSON
types in the recording header, huge numbers.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sweepmap.conventions import MATERIAL_CLASSES, TARGET_CATEGORIES
from sweepmap.imaging.output import MapsError, read_maps, write_maps
from sweepmap.io.importer import ImportError_, import_tables
from sweepmap.io.session import read_session
from sweepmap.multitone.recording import (
    METADATA_KEY,
    Recording,
    RecordingError,
    read_recording,
    validate,
    write_recording,
)
from sweepmap.targets.output import TargetsFileError, read_targets, write_targets
from sweepmap.types import Targets
from test_reliability_inputs_toml import BAD_VALUES, EXAMPLES, FUZZ, assert_valid_session

JUNK_CELLS = ["nan", "inf", "-inf", "1e400", "", "abc", "true", "1,5", "9007199254740993",
              "\uff11", "ferrous ", "DIG", "cannot decide", '"', "0x1p3"]  # fmt: skip


def _flip_or_cut(data: bytes, draw: Callable[[st.SearchStrategy[Any]], Any]) -> bytes:
    raw = bytearray(data)
    if draw(st.booleans()):
        return bytes(raw[: draw(st.integers(0, len(raw) - 1))])
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(0, len(raw) - 1))
        raw[i] ^= 1 << draw(st.integers(0, 7))
    return bytes(raw)


# -- targets.csv ------------------------------------------------------------------------------
def _targets() -> Targets:
    k = 4
    rng = np.random.default_rng(2)
    return Targets(
        target_id=np.array(["T1", "T2", "T3", "A1"]),
        position_n=np.c_[rng.normal(size=(k, 2)), [-0.05, -0.03, -0.1, np.nan]],
        position_sd_n=np.abs(rng.normal(size=(k, 3))) * 0.01,
        polarizability=rng.normal(size=k) * 1e-6 + 1j * rng.normal(size=k) * 1e-7,
        polarizability_sd=np.full(k, 1e-7),
        principal=np.asarray(rng.normal(size=(k, 3)) * 1e-6, dtype=np.complex128),
        snr=np.array([30.0, 12.0, 8.0, np.nan]),
        material=np.array(["ferrous", "non-ferrous", "unknown", "unknown"]),
        diameter=np.array([0.01, 0.02, 0.005, np.nan]),
        p_threat=np.array([0.9, 0.4, 0.05, np.nan]),
        category=np.array(["dig", "cannot-decide", "likely-clutter", "cannot-analyse"]),
        label=np.array(["ap-mine-low-metal", "", "foil-aluminium", "area: navigation gap"]),
        fit_rmse=np.full(k, 0.01),
        area_m2=np.array([np.nan, np.nan, np.nan, 0.02]),
    )


@pytest.fixture(scope="module")
def targets_csv(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = write_targets(_targets(), tmp_path_factory.mktemp("t") / "targets.csv")
    back = read_targets(path)
    np.testing.assert_array_equal(back.target_id, _targets().target_id)
    return path.read_bytes()


@st.composite
def damaged_targets(draw: st.DrawFn, raw: bytes) -> bytes:
    how = draw(st.sampled_from(["bytes", "cell", "cell", "ragged", "drop", "duplicate", "blank"]))
    if how == "bytes":
        return _flip_or_cut(raw, draw)
    rows = list(csv.reader(io.StringIO(raw.decode())))
    header, body = rows[0], rows[1:]
    i = draw(st.integers(0, len(body) - 1))
    j = draw(st.integers(0, len(header) - 1))
    if how == "cell":
        body[i][j] = draw(st.sampled_from(JUNK_CELLS))
    elif how == "ragged":
        body[i] = body[i][:-1] if draw(st.booleans()) else [*body[i], "x"]
    elif how == "drop":
        for r in rows:
            del r[j]
    elif how == "duplicate":
        body.append(list(body[i]))
    else:
        body.insert(i, [])
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows([header, *body])
    return buf.getvalue().encode()


def assert_valid_targets(t: Targets) -> None:
    n = len(t)
    assert t.position_n.shape == (n, 3) and t.principal.shape == (n, 3)
    assert len(set(t.target_id.tolist())) == n and all(t.target_id)
    assert set(t.category.tolist()) <= set(TARGET_CATEGORIES)
    assert set(t.material.tolist()) <= set(MATERIAL_CLASSES)
    for name in ("position_n", "position_sd_n", "snr", "diameter", "p_threat", "area_m2"):
        assert not np.any(np.isinf(getattr(t, name))), name  # NaN = missing, never inf


@FUZZ
@given(data=st.data())
def test_targets_csv_damaged(
    targets_csv: bytes, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    path = tmp_path_factory.mktemp("t") / "targets.csv"
    path.write_bytes(data.draw(damaged_targets(targets_csv)))
    try:
        t = read_targets(path)
    except TargetsFileError as exc:
        assert str(path) in str(exc)
        return
    assert_valid_targets(t)


@pytest.mark.parametrize(
    ("cell", "column", "words"),
    [
        ("abc", "easting", "is not a number"),
        ("inf", "depth", "'inf'"),
        ("DIG", "category", "is not one of"),
        ("steel", "material", "is not one of"),
        ("", "rank", "has no rank"),
    ],
)
def test_targets_csv_cells_are_located(
    targets_csv: bytes, tmp_path: Path, cell: str, column: str, words: str
) -> None:
    rows = list(csv.reader(io.StringIO(targets_csv.decode())))
    rows[2][rows[0].index(column)] = cell  # data row 1
    path = tmp_path / "targets.csv"
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    with pytest.raises(TargetsFileError) as info:
        read_targets(path)
    assert "row 1" in str(info.value) and words in str(info.value)


def test_targets_csv_not_utf8_or_missing(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_bytes(b"\xff\xfetarget_id\n")
    with pytest.raises(TargetsFileError, match="cannot be read"):
        read_targets(tmp_path / "a.csv")
    with pytest.raises(TargetsFileError, match="cannot be read"):
        read_targets(tmp_path / "missing.csv")


# -- maps.nc ----------------------------------------------------------------------------------
def _maps() -> xr.Dataset:
    rng = np.random.default_rng(4)
    ny, nx = 9, 14
    re, im = rng.normal(size=(ny, nx)), rng.normal(size=(ny, nx))
    mask = rng.random((ny, nx)) > 0.2
    re[~mask] = np.nan
    return xr.Dataset(
        {
            "re": (("northing", "easting"), re),
            "im": (("northing", "easting"), im),
            "magnitude": (("northing", "easting"), np.hypot(re, im)),
            "count": (("northing", "easting"), mask.astype(np.int32) * 3),
            "mask": (("northing", "easting"), mask),
            "filled": (("northing", "easting"), np.zeros((ny, nx), bool)),
        },
        coords={"easting": 0.005 * np.arange(nx), "northing": -0.02 + 0.005 * np.arange(ny)},
        attrs={"spacing": 0.005, "method": "mean", "ground_balanced": True},
    )


@pytest.fixture(scope="module")
def maps_nc(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return write_maps(_maps(), tmp_path_factory.mktemp("m") / "maps.nc").read_bytes()


@FUZZ
@given(data=st.data())
def test_maps_nc_damaged(
    maps_nc: bytes, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    """Cut or flipped: a MapsError naming the file, or -- the damage missed everything that
    matters -- exactly the maps that were written (every variable has a checksum)."""
    path = tmp_path_factory.mktemp("m") / "maps.nc"
    path.write_bytes(_flip_or_cut(maps_nc, data.draw))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            ds = read_maps(path)
    except MapsError as exc:
        assert str(path) in str(exc)
        return
    ref = _maps()
    for name in ref.data_vars:
        np.testing.assert_array_equal(ds[name].values, ref[name].values)
    for name in ("easting", "northing"):
        np.testing.assert_array_equal(ds[name].values, ref[name].values)
    assert ds.attrs["spacing"] == ref.attrs["spacing"] and ds.attrs["method"] == "mean"


def test_maps_nc_checksum_trailer(maps_nc: bytes, tmp_path: Path) -> None:
    """GIVEN a maps file as written, THEN it ends with the SHA-256 trailer of every byte
    before it; a flipped bit anywhere before it, or in its digest, is a MapsError naming the
    checksum (checked before HDF5 parses the file); without the trailer the same bytes read
    as the same maps (a netCDF reader that ignores it sees a plain file)."""
    import hashlib

    from sweepmap.imaging.output import CHECKSUM_TRAILER

    body, tail = maps_nc[: -(len(CHECKSUM_TRAILER) + 65)], maps_nc[-(len(CHECKSUM_TRAILER) + 65) :]
    assert tail == CHECKSUM_TRAILER + hashlib.sha256(body).hexdigest().encode() + b"\n"
    for i in (len(body) // 3, len(body) - 1, len(body) + len(CHECKSUM_TRAILER) + 3):
        raw = bytearray(maps_nc)
        raw[i] ^= 0x10
        path = tmp_path / f"flip{i}.nc"
        path.write_bytes(bytes(raw))
        with pytest.raises(MapsError, match="checksum"):
            read_maps(path)
    plain = tmp_path / "plain.nc"
    plain.write_bytes(body)
    ds = read_maps(plain)
    np.testing.assert_array_equal(ds["re"].values, _maps()["re"].values)
    cut = tmp_path / "cut.nc"
    cut.write_bytes(maps_nc[:-20])
    with pytest.raises(MapsError, match="trailer"):
        read_maps(cut)


def test_maps_nc_not_hdf5_or_missing(tmp_path: Path) -> None:
    (tmp_path / "maps.nc").write_bytes(b"not netCDF at all")
    with pytest.raises(MapsError, match="not a readable maps file"):
        read_maps(tmp_path / "maps.nc")
    with pytest.raises(MapsError, match="no such maps file"):
        read_maps(tmp_path / "missing.nc")


def test_maps_nc_without_its_grid(tmp_path: Path) -> None:
    ds = _maps().assign_coords(easting=np.r_[0.0, 0.0, 0.005 * np.arange(2, 14)])
    with pytest.raises(MapsError, match="easting cell centres"):
        read_maps(write_maps(ds, tmp_path / "maps.nc"))


# -- multi-tone recordings --------------------------------------------------------------------
@pytest.fixture(scope="module")
def recording_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sweepmap.multitone.reception import ReceptionSetup, simulate_recording
    from sweepmap.multitone.waveform import sinc_excitation

    rec = simulate_recording(ReceptionSetup(), sinc_excitation(), 0.004, rng=0)
    return write_recording(rec, tmp_path_factory.mktemp("rec") / "r.parquet")


def _header_paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append((*prefix, k))
            out += _header_paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append((*prefix, i))
            out += _header_paths(v, (*prefix, i))
    return out


JSON_BAD = st.one_of(
    BAD_VALUES.filter(lambda v: not hasattr(v, "isoformat")),
    st.sampled_from([None, 10**400, 2000, -3, 1e-300, [1.0, "x"], {"kind": 1}]),
)


@FUZZ
@given(data=st.data())
def test_multitone_recording_damaged(
    recording_file: Path, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    """The JSON header with wrong types, huge and non-finite values, or the Parquet bytes
    damaged: a RecordingError naming the file, or a recording that passes its own checks."""
    path = tmp_path_factory.mktemp("r") / "r.parquet"
    if data.draw(st.booleans()):
        path.write_bytes(_flip_or_cut(recording_file.read_bytes(), data.draw))
    else:
        table = pq.read_table(recording_file)
        head = json.loads(table.schema.metadata[METADATA_KEY])
        for _ in range(data.draw(st.integers(1, 3))):
            where = data.draw(st.sampled_from(_header_paths(head)))
            node = head
            for p in where[:-1]:
                node = node[p]
            if data.draw(st.booleans()):
                node[where[-1]] = copy.deepcopy(data.draw(JSON_BAD))  # never alias a draw
            elif isinstance(node, dict):
                del node[where[-1]]
        text = json.dumps(head, default=str)  # NaN and Infinity are written as JSON allows
        pq.write_table(table.replace_schema_metadata({METADATA_KEY: text.encode()}), path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            rec = read_recording(path)
    except RecordingError as exc:
        assert str(path) in str(exc)
        return
    assert isinstance(rec, Recording) and validate(rec) == []
    assert np.all(np.isfinite(rec.time)) and math.isfinite(rec.adc_lsb_v) and rec.adc_lsb_v > 0
    assert isinstance(rec.waveform_kind, str) and isinstance(rec.info, dict)


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda h: h.update(adc={"bits": 2000, "full_scale_v": 1.0}), "adc_bits"),
        (lambda h: h.update(sample_rate_hz=10**400), "sample_rate_hz"),
        (lambda h: h.update(sample_rate_hz=float("nan")), "sample_rate_hz"),
        # a denormal rate (found by hypothesis): every time computed from it overflowed
        (lambda h: h.update(sample_rate_hz=5e-324), "sample_rate_hz"),
        (lambda h: h["waveform"].update(params=[1, 2]), "params"),
        (lambda h: h["waveform"].update(kind=["sinc"]), "kind"),
        (lambda h: h.update(air_reference=5), "air_reference"),
    ],
)
def test_multitone_header_fields_are_named(
    recording_file: Path, tmp_path: Path, change: Any, words: str
) -> None:
    table = pq.read_table(recording_file)
    head = json.loads(table.schema.metadata[METADATA_KEY])
    change(head)
    path = tmp_path / "r.parquet"
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: json.dumps(head).encode()}), path)
    with pytest.raises(RecordingError) as info:
        read_recording(path)
    assert str(path) in str(info.value) and words in str(info.value)


def test_multitone_header_not_an_object(recording_file: Path, tmp_path: Path) -> None:
    table = pq.read_table(recording_file)
    path = tmp_path / "r.parquet"
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: b"[1, 2]"}), path)
    with pytest.raises(RecordingError, match="not a JSON object"):
        read_recording(path)


def test_multitone_samples_with_nulls(recording_file: Path, tmp_path: Path) -> None:
    table = pq.read_table(recording_file)
    rx = table.column("rx").to_pylist()
    rx[10] = None
    path = tmp_path / "r.parquet"
    pq.write_table(table.set_column(2, "rx", pa.array(rx, table.column("rx").type)), path)
    with pytest.raises(RecordingError, match=r"NaN|null|missing"):
        read_recording(path)


# -- plain tables (sweepmap import) -----------------------------------------------------------
def _plain_table(n: int = 40) -> str:
    rng = np.random.default_rng(5)
    lines = ["# time acc gyro", "t ax ay az gx gy gz"]
    for i in range(n):
        acc = rng.normal(0, 0.05, 3) + np.array([0, 0, 9.81])
        gyro = rng.normal(0, 0.01, 3)
        lines.append(" ".join(repr(float(v)) for v in (0.01 * i, *acc, *gyro)))
    return "\n".join(lines) + "\n"


COLUMNS = ["time", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"]


@FUZZ
@given(data=st.data())
def test_import_tables_damaged(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    """A plain table cut, flipped, with junk cells, ragged or reordered lines: an ImportError_
    naming the file, or a session that the session reader reads as valid."""
    lines = _plain_table().splitlines()
    how = data.draw(st.sampled_from(["bytes", "cell", "ragged", "swap", "duplicate", "header"]))
    if how == "bytes":
        text = _flip_or_cut("\n".join(lines).encode(), data.draw)
    else:
        i = data.draw(st.integers(2, len(lines) - 1))
        cells = lines[i].split()
        if how == "cell":
            cells[data.draw(st.integers(0, len(cells) - 1))] = data.draw(
                st.sampled_from([c for c in JUNK_CELLS if " " not in c and c])
            )
            lines[i] = " ".join(cells)
        elif how == "ragged":
            lines[i] = " ".join(cells[:-1])
        elif how == "swap":
            k = data.draw(st.integers(2, len(lines) - 1))
            lines[i], lines[k] = lines[k], lines[i]
        elif how == "duplicate":
            lines.insert(i, lines[i])
        else:
            lines.insert(i, "ax ay az")
        text = "\n".join(lines).encode()
    d = tmp_path_factory.mktemp("imp")
    (d / "imu.txt").write_bytes(text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # notices (headers skipped, the session's warnings)
        warnings.simplefilter("error", RuntimeWarning)
        try:
            out = import_tables([d / "imu.txt"], [COLUMNS], "si", d / "s")
        except ImportError_ as exc:
            assert str(d / "imu.txt") in str(exc) or exc.findings, str(exc)
            return
        assert_valid_session(read_session(out))


# -- ROS 2 bags -------------------------------------------------------------------------------
@pytest.fixture(scope="module", params=["sqlite3", "mcap"])
def bag_file(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    plugin = StoragePlugin.SQLITE3 if request.param == "sqlite3" else StoragePlugin.MCAP
    folder = tmp_path_factory.mktemp("bag") / "bag"

    def header(ns: int) -> Any:
        stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id="imu")

    def vec(x: float, y: float, z: float) -> Any:
        return t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    with Writer(folder, version=9, storage_plugin=plugin) as w:
        imu = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        det = w.add_connection("/det", "geometry_msgs/msg/Vector3Stamped", typestore=ts)
        for i in range(30):
            ns = 1_750_000_000 * 10**9 + i * 10_000_000
            msg = t["sensor_msgs/msg/Imu"](
                header=header(ns),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.r_[-1.0, np.zeros(8)],
                angular_velocity=vec(0.001 * i, 0.0, 0.0),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=vec(0.0, 0.01, 9.81),
                linear_acceleration_covariance=np.zeros(9),
            )
            w.write(imu, ns, ts.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
            if i % 2 == 0:
                d = t["geometry_msgs/msg/Vector3Stamped"](header=header(ns), vector=vec(1e-3, 0, 0))
                w.write(det, ns, ts.serialize_cdr(d, "geometry_msgs/msg/Vector3Stamped"))
    (data,) = [p for p in folder.iterdir() if p.suffix in (".db3", ".mcap")]
    return data


@settings(
    max_examples=max(8, EXAMPLES // 4),
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_rosbag_damaged(
    bag_file: Path, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    """A bag file cut or with flipped bits: a BagError naming the file, or a valid session."""
    from sweepmap.io.rosbag import BagError, RosbagNotice, import_bag

    d = tmp_path_factory.mktemp("bagx")
    path = d / bag_file.name
    path.write_bytes(_flip_or_cut(bag_file.read_bytes(), data.draw))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RosbagNotice)
        try:
            import_bag(path, d / "out")
        except BagError as exc:
            assert str(path) in str(exc) or exc.findings, str(exc)
            return
    assert_valid_session(read_session(d / "out"))
