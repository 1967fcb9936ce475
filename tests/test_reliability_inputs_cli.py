"""The command line on bad input (issue 10, "readers"): ``simulate``, ``process``,
``calibrate``, ``inspect``, ``import``, ``recover``, ``spectra``, ``live`` and ``replay``.

The convention (sweepmap.cli): bad input exits with code 2 and one ``error:`` message that
names the file and the problem; ``inspect`` exits 1 when the session has errors (its report
lists them); a processing stage that fails makes ``process`` exit 1 with the stage's message.
Never a Python traceback, never an exception escaping the command.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner, Result

from sweepmap.cli import app
from test_reliability_inputs_toml import damaged_text

runner = CliRunner()
EXAMPLES = int(os.environ.get("SWEEPMAP_FUZZ_EXAMPLES", "60"))


def run(*args: str | Path) -> Result:
    result = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(
        result.exception
    )
    return result


def has(result: Result, words: str) -> bool:
    """``words`` in the output, ignoring white space (rich wraps long lines anywhere)."""
    return "".join(words.split()) in "".join(result.output.split())


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    """Bad input files of every kind, by name."""
    f = {
        "malformed.toml": "[imu\n",
        "wrong-type.toml": 'base = "pinpoint"\n[imu]\nrate_hz = "fast"\n',
        "huge-rate.toml": 'base = "pinpoint"\n[imu]\nrate_hz = 1e308\n',
        "negative-noise.toml": 'base = "pinpoint"\n[detector]\nnoise_v = -1.0\n',
        "huge-int.toml": 'base = "pinpoint"\nseed = 1' + "0" * 400 + "\n",
        "config-bad.toml": "[imaging]\nspacing = 'fine'\n",
        "config-unknown.toml": "[imaging]\nspacin = 0.01\n",
        "calibration-bad.toml": 'format = "sweepmap-calibration/1"\n[accelerometer]\nscale = "x"\n',
        "calibration-nan.toml": 'format = "sweepmap-calibration/1"\n[accelerometer]\n'
        "static_intervals = 3\nrmse_before = 1.0\nrmse_after = 0.1\nbias = [0, 0, 0]\n"
        "scale = [1, 1, nan]\nmisalignment_deg = [0, 0, 0]\n",
        "garbage.bin": "\x00\x01SWMLOG?not a log",
    }
    out = {}
    for name, text in f.items():
        (tmp_path / name).write_text(text)
        out[name] = tmp_path / name
    (tmp_path / "latin1.toml").write_bytes(b"kind = \xe9\n")
    out["latin1.toml"] = tmp_path / "latin1.toml"
    return out


@pytest.mark.parametrize(
    ("scenario", "words"),
    [
        ("malformed.toml", "not valid TOML"),
        ("wrong-type.toml", "[imu] rate_hz = 'fast'"),
        ("huge-rate.toml", "[imu] rate_hz = 1e+308"),
        ("negative-noise.toml", "[detector] noise_v = -1.0"),
        ("huge-int.toml", "seed"),
        ("latin1.toml", "not UTF-8"),
        ("missing.toml", "no such scenario file"),
    ],
)
def test_simulate_bad_scenario(
    files: dict[str, Path], tmp_path: Path, scenario: str, words: str
) -> None:
    path = files.get(scenario, tmp_path / scenario)
    result = run("simulate", path, "--out", tmp_path / "out", "--duration", "0.3")
    assert result.exit_code == 2
    assert "error:" in result.output and has(result, words)
    assert not (tmp_path / "out").exists()  # nothing written


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--seed", "-1"], "seed must be >= 0"),
        (["--targets", "-3"], "random targets must be 0 to 1000"),
        (["--targets", "1000000"], "random targets must be 0 to 1000"),
        (["--duration", "-1"], "--duration must be positive"),
        (["--duration", "1e9"], "the simulator needs 2 to"),
        (["--format", "xml"], "parquet or csv"),
    ],
)
def test_simulate_bad_options(tmp_path: Path, args: list[str], words: str) -> None:
    result = run("simulate", "pinpoint", "--out", tmp_path / "out", *args)
    assert result.exit_code == 2 and has(result, words)


@pytest.mark.parametrize(
    ("config", "words"),
    [
        ("config-bad.toml", "spacing: expected a number"),
        ("config-unknown.toml", "unknown key 'spacin'"),
        ("malformed.toml", "not valid TOML"),
        ("missing.toml", "cannot be read"),
    ],
)
def test_process_bad_config(
    io_tiny_session: Path, files: dict[str, Path], tmp_path: Path, config: str, words: str
) -> None:
    path = files.get(config, tmp_path / config)
    result = run("process", io_tiny_session, "--out", tmp_path / "out", "--config", path)
    assert result.exit_code == 2 and has(result, str(path)) and has(result, words)


@pytest.mark.parametrize(
    ("calibration", "words"),
    [
        ("calibration-bad.toml", "scale: 'x' is not a list of numbers"),
        ("calibration-nan.toml", "scale: must be finite"),
        ("malformed.toml", "not valid TOML"),
        ("missing.toml", "no such calibration file"),
    ],
)
def test_process_bad_calibration_fails_its_stage(
    io_tiny_session: Path, files: dict[str, Path], tmp_path: Path, calibration: str, words: str
) -> None:
    """A bad calibration file fails the calibration stage (exit 1): the stages after it are
    not run, and the message names the file and the key."""
    path = files.get(calibration, tmp_path / calibration)
    result = run("process", io_tiny_session, "--out", tmp_path / "out", "--calibration", path)
    assert result.exit_code == 1
    assert "failed" in result.output and has(result, words)
    assert has(result, "not run: an upstream stage failed")


def test_process_stage_messages_keep_their_brackets(
    io_tiny_session: Path, files: dict[str, Path], tmp_path: Path
) -> None:
    path = files["calibration-bad.toml"]
    result = run("process", io_tiny_session, "--out", tmp_path / "out", "--calibration", path)
    assert has(result, "[accelerometer] scale")


def test_process_and_calibrate_bad_sessions(io_tiny_session: Path, tmp_path: Path) -> None:
    """A session that does not exist, a file instead of a directory, a damaged session.toml:
    exit 2 and the session reader's findings."""
    (io_tiny_session / "imu.csv").write_text("time,acc_x\n0,1\n")
    cases = [
        (tmp_path / "missing", "session directory does not exist"),
        (io_tiny_session / "session.toml", "not a directory"),
        (io_tiny_session, "imu.csv, column 'acc_y': required column missing"),
    ]
    for session, words in cases:
        for command in ("process", "calibrate"):
            result = run(command, session, "--out", tmp_path / "out")
            assert result.exit_code == 2, result.output
            assert has(result, words)


def test_inspect_a_broken_session_lists_the_problems(io_tiny_session: Path) -> None:
    (io_tiny_session / "detector.csv").write_text("time,re,im\n0,1,nan\n0,2,3\n")
    result = run("inspect", io_tiny_session)
    assert result.exit_code == 1
    assert has(result, "detector.csv") and has(result, "'im'") and has(result, "duplicated")


@pytest.mark.parametrize(
    ("command", "words"),
    [
        (["recover", "{garbage.bin}", "--out", "{tmp}/r"], "not a sweepmap live log"),
        (["spectra", "{garbage.bin}", "--out", "{tmp}/sp"], "not a readable Parquet file"),
        (
            [
                "import",
                "{garbage.bin}",
                "-c",
                "time,acc_x,acc_y,acc_z,gyro_x,gyro_y,gyro_z",
                "--out",
                "{tmp}/i",
            ],
            "not a text file",
        ),
        (["live", "--source", "udp://nowhere:port", "--duration", "0.1"], "port must be a number"),
        (
            [
                "live",
                "--source",
                "udp://127.0.0.1:0",
                "--duration",
                "0.1",
                "--calibration",
                "{calibration-bad.toml}",
            ],
            "[accelerometer] scale",
        ),
        (["replay", "{tmp}/missing", "--to", "udp://127.0.0.1:9"], "does not exist"),
    ],
)
def test_other_commands_on_bad_files(
    files: dict[str, Path], tmp_path: Path, command: list[str], words: str
) -> None:
    names = {k: str(v) for k, v in files.items()} | {"tmp": str(tmp_path)}
    args = []
    for a in command:
        for k, v in names.items():
            a = a.replace("{" + k + "}", v)
        args.append(a)
    (tmp_path / "garbage.bin").write_bytes(b"\xff\xfe\x00garbage")
    result = run(*args)
    assert result.exit_code == 2 and "error:" in result.output and has(result, words)


# -- fuzz: inspect and simulate on damaged files ------------------------------------------------
@settings(
    max_examples=max(10, EXAMPLES // 3),
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data(), file=st.sampled_from(["session.toml", "imu.csv", "detector.csv"]))
def test_inspect_damaged_sessions(
    io_tiny_session: Path,
    tmp_path_factory: pytest.TempPathFactory,
    data: st.DataObject,
    file: str,
) -> None:
    """``inspect`` on a damaged session: exit 0 (the damage was harmless) or 1 with the
    damaged file in the report; never a traceback."""
    root = Path(shutil.copytree(io_tiny_session, tmp_path_factory.mktemp("ins") / "s"))
    raw = bytearray((root / file).read_bytes())
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        for _ in range(data.draw(st.integers(1, 5))):
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
    (root / file).write_bytes(bytes(raw))
    result = run("inspect", root)
    assert result.exit_code in (0, 1)
    if result.exit_code == 1:
        assert "error" in result.output


@settings(
    max_examples=max(6, EXAMPLES // 8),
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_simulate_damaged_scenarios(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    """``simulate`` on a damaged scenario (0.3 s): exit 0 and a session, or exit 2 with an
    error naming the problem; never a traceback."""
    doc = {
        "base": "lab-stand",
        "duration_s": 0.3,
        "imu": {"rate_hz": 100.0, "jitter_s": 0.0},
        "detector": {"noise_v": 0.01, "bits": 14},
        "head": {"diameter_m": 0.28},
    }
    d = tmp_path_factory.mktemp("sim")
    (d / "s.toml").write_bytes(data.draw(damaged_text(doc)))
    result = run("simulate", d / "s.toml", "--out", d / "out", "--duration", "0.3")
    assert result.exit_code in (0, 2), result.output
    if result.exit_code == 2:
        assert "error:" in result.output
    else:
        assert (d / "out" / "session.toml").is_file()


def test_simulate_reads_a_scenario_written_by_tomli_w(tmp_path: Path) -> None:
    """The fuzz above starts from a valid document: it simulates."""
    (tmp_path / "s.toml").write_text(tomli_w.dumps({"base": "lab-stand", "duration_s": 0.3}))
    result = run("simulate", tmp_path / "s.toml", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output


def test_simulate_motion_values_of_the_wrong_shape(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text('base = "pinpoint"\n[motion]\nperiod_s = 2\n')
    result = runner.invoke(app, ["simulate", str(tmp_path / "s.toml"), "--out",
                                 str(tmp_path / "out"), "--duration", "0.3"])  # fmt: skip
    assert result.exit_code == 2 and "[motion]" in result.output
