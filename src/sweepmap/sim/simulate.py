"""The instrument simulator: a scenario in, a :class:`~sweepmap.types.Session` out.

The session holds exactly the types the real instrument's logs are read into, with
``truth`` beside them; :func:`simulate_to` writes it in the session format, so
simulate -> read round-trips. The physics (head, objects, soil, Earth) is the package's own
:mod:`sweepmap.physics`, shared with the processing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sweepmap import rotations
from sweepmap.conventions import MU0
from sweepmap.physics import earth
from sweepmap.physics import head as headmod
from sweepmap.physics import soil as soilmod
from sweepmap.sim import faults as faultmod
from sweepmap.sim import patterns, sensors
from sweepmap.sim.motion import Trajectory, imu_kinematics
from sweepmap.sim.scenario import RandomTargets, Scenario, ScenarioError, TargetSpec
from sweepmap.sim.targets import Part, marker_parts, random_targets, target_parts, truth_target
from sweepmap.types import (
    DetectorData,
    ImuConfig,
    ImuData,
    InclinometerData,
    MarkerPasses,
    MarkerSpec,
    RangeData,
    Session,
    SessionConfig,
    Truth,
    TruthTrajectory,
)

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Progress = Callable[[str, float], None]

#: Objects further than this (horizontally) from the coil centre contribute < 1e-5 of their
#: peak signal to a 0.28 m head and are skipped.
INFLUENCE_RADIUS_M = 0.7
MAG_DISTORTION_MIN_DISTANCE_M = 0.02


def _noop(step: str, fraction: float) -> None:
    pass


def _parts(
    scenario: Scenario, rng: np.random.Generator, markers: tuple[MarkerSpec, ...]
) -> tuple[list[TargetSpec], list[Part]]:
    """The targets' specifications and every metal part the physics sees: the targets' and
    those of the physical ``markers`` (the declared ones after the marker faults)."""
    specs = list(scenario.targets) + random_targets(
        scenario.random_targets, rng, len(scenario.targets) + 1
    )
    parts: list[Part] = []
    for spec in specs:
        try:
            parts.extend(target_parts(spec))
        except ValueError as exc:
            raise ScenarioError(f"target {spec.id!r}: {exc}") from None
    for marker in markers:
        parts.extend(marker_parts(marker))
    return specs, parts


def detector_signal(
    head: headmod.DoubleDHead,
    parts: list[Part],
    position_n: FloatArray,
    quat_nb: FloatArray,
) -> ComplexArray:
    """Noise-free detector output [V] of all parts for head poses (N,3), (N,4)."""
    return detector_signals(head, parts, position_n, quat_nb, (head.config.frequency_hz,))[0]


def detector_signals(
    head: headmod.DoubleDHead,
    parts: list[Part],
    position_n: FloatArray,
    quat_nb: FloatArray,
    frequencies_hz: tuple[float, ...],
) -> ComplexArray:
    """Noise-free detector output [V] of all parts at several carriers, (F, N).

    The coil fields are computed once per part and pose; each carrier has its own moment
    tensor (``Part.moment_n(f)``) and induction factor ``-i omega_f mu0 I_T``
    (:func:`sweepmap.physics.head.object_emf`), with the head's gain and phase offset
    (:func:`sweepmap.physics.head.detector_output`). ``tx_current_a`` is the amplitude of each
    carrier.
    """
    n = len(position_n)
    freqs = tuple(float(f) for f in frequencies_hz)
    out = np.zeros((len(freqs), n), dtype=complex)
    r_bn = np.transpose(rotations.as_matrix(quat_nb), (0, 2, 1))
    current = head.config.tx_current_a
    for part in parts:
        d_n = part.position_n - position_n
        near = np.hypot(d_n[:, 0], d_n[:, 1]) < INFLUENCE_RADIUS_M
        if not near.any():
            continue
        r = r_bn[near]
        points_b = np.einsum("nij,nj->ni", r, d_n[near])
        h_t, h_r = headmod.coil_fields_b(head, points_b)
        # fields rotated into site axes once: h_R . M_n . h_T with M_n per carrier
        h_t_n = np.einsum("nji,nj->ni", r, h_t)
        h_r_n = np.einsum("nji,nj->ni", r, h_r)
        for k, f in enumerate(freqs):
            coupling = np.einsum("ni,ij,nj->n", h_r_n, part.moment_n(f), h_t_n)
            emf = -1j * 2.0 * math.pi * f * MU0 * current * coupling
            out[k, near] += headmod.detector_output(head, emf)
    return out


def _mag_distortion_n(parts: list[Part], b_earth_n: FloatArray, points_n: FloatArray) -> FloatArray:
    """Static field [uT] of the dipoles that ferrous parts acquire in the Earth's field."""
    out = np.zeros_like(points_n)
    h_n = b_earth_n * 1e-6 / MU0
    for part in parts:
        if part.body.properties.mu_r <= 1.05:
            continue
        m = np.real(part.moment_n(1e-3)) @ h_n  # induced moment [A m^2] at DC
        r = points_n - part.position_n
        dist = np.maximum(np.linalg.norm(r, axis=1), MAG_DISTORTION_MIN_DISTANCE_M)
        rhat = r / dist[:, None]
        b = MU0 / (4 * math.pi) * (3 * (rhat @ m)[:, None] * rhat - m) / dist[:, None] ** 3
        out += b * 1e6
    return out


def _marker_passes(
    traj: Trajectory, markers: tuple[MarkerSpec, ...], t: FloatArray
) -> MarkerPasses:
    """Passes of the coil centre over the (physical) ``markers``."""
    p = traj.position_n(t)
    rows: list[tuple[float, str, float, float, float]] = []
    for m in markers:
        u = np.array([math.cos(m.axis), math.sin(m.axis)])
        w = np.array([-u[1], u[0]])
        d = p[:, :2] - [m.easting, m.northing]
        along, lateral = d @ u, d @ w
        idx = np.flatnonzero(np.sign(along[1:]) != np.sign(along[:-1]))
        for k in idx:
            frac = along[k] / (along[k] - along[k + 1])
            lat = lateral[k] + frac * (lateral[k + 1] - lateral[k])
            if abs(lat) > 0.2:
                continue
            tk = t[k] + frac * (t[k + 1] - t[k])
            vk = traj.velocity_n(np.array([tk]))[0]
            height = float(traj.position_n(np.array([tk]))[0, 2]) + m.depth_m
            rows.append((tk, m.id, float(vk[:2] @ u), height, float(lat)))
    rows.sort()
    return MarkerPasses(
        time=np.array([r[0] for r in rows]),
        marker_id=np.array([r[1] for r in rows], dtype=str),
        speed=np.array([r[2] for r in rows]),
        height=np.array([r[3] for r in rows]),
        lateral_offset=np.array([r[4] for r in rows]),
    )


def _range(
    scenario: Scenario, traj: Trajectory, soil: soilmod.SoilModel | None, rng: np.random.Generator
) -> RangeData | None:
    cfg = scenario.range
    if not cfg.enabled or not scenario.range_sensors:
        return None
    clock = sensors.ClockSpec(cfg.rate_hz, cfg.drift_ppm, cfg.jitter_s)
    t = clock.sample_times(0.0, scenario.duration_s, rng)
    p = traj.position_n(t)
    r_nb = rotations.as_matrix(traj.quat_nb(t))
    out = np.full((len(t), len(scenario.range_sensors)), np.nan)
    for k, s in enumerate(scenario.range_sensors):
        pos = p + np.einsum("nij,j->ni", r_nb, s.position_b)
        d = np.einsum("nij,j->ni", r_nb, s.direction_b)
        # first guess at the mean ground, then one refinement at the hit point
        rng_m = pos[:, 2] / np.maximum(-d[:, 2], 1e-3)
        if soil is not None:
            for _ in range(2):
                hit = pos + rng_m[:, None] * d
                rng_m = (pos[:, 2] - soil.surface(hit[:, 0], hit[:, 1])) / np.maximum(
                    -d[:, 2], 1e-3
                )
        # vegetation patches return early (grass tops)
        hit = pos + rng_m[:, None] * d
        veg = soilmod.random_field(hit[:, 0], hit[:, 1], 1.0, 0.2, scenario.seed, 7)
        in_veg = veg > _normal_quantile(1.0 - cfg.vegetation_fraction)
        rng_m = rng_m - in_veg * cfg.vegetation_height_m * rng.uniform(0.3, 1.0, len(t))
        rng_m = rng_m + rng.normal(0, cfg.noise_m, len(t))
        bad = (d[:, 2] > -0.2) | (rng_m < cfg.min_m) | (rng_m > cfg.max_m)
        # dropouts: bursts as a Poisson process
        n_drop = rng.poisson(cfg.dropout_per_s * scenario.duration_s)
        for start in rng.uniform(0, scenario.duration_s, n_drop):
            bad |= (t >= start) & (t < start + rng.exponential(cfg.dropout_mean_s))
        out[:, k] = np.where(bad, np.nan, rng_m)
    return RangeData(t, out)


def _sensor_errors(
    acc: sensors.TriadTruth,
    gyro: sensors.TriadTruth,
    mag: sensors.TriadTruth,
    iron: sensors.MagnetometerTruth,
) -> dict[str, FloatArray]:
    """The drawn device errors, for truth/sensor_errors.toml (units of each triad's SI)."""
    out: dict[str, FloatArray] = {}
    for name, triad in (("accelerometer", acc), ("gyroscope", gyro), ("magnetometer", mag)):
        out[f"{name}_bias"] = triad.bias
        out[f"{name}_scale"] = triad.scale
        out[f"{name}_misalignment"] = triad.misalignment
    out["magnetometer_hard_iron"] = iron.hard_iron
    out["magnetometer_soft_iron"] = iron.soft_iron.ravel()
    return out


def _normal_quantile(p: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(p))


def simulate(scenario: Scenario, progress: Progress | None = None) -> Session:
    """Simulate a session.

    Parameters
    ----------
    scenario : Scenario
        From :func:`sweepmap.sim.scenario.load_scenario`.
    progress : callable(step, fraction), optional
        Called as the work goes on, for a progress display.

    Returns
    -------
    Session
        Streams, configuration, markers, reference passes and truth, ``path`` None.
    """
    say = progress or _noop
    # faults first: a bad one is reported before any work; marker faults change the physics
    faultmod.validate_faults(scenario.faults, scenario.markers)
    markers_n = faultmod.physical_markers(scenario.markers, scenario.faults)
    rng = np.random.default_rng(scenario.seed)
    device_rng = np.random.default_rng(scenario.imu.device_seed)
    pattern = str(scenario.motion.get("pattern", "pinpoint"))
    if pattern not in patterns.PATTERNS:
        raise ScenarioError(f"[motion] pattern = {pattern!r}; known: {sorted(patterns.PATTERNS)}")
    params = {k: v for k, v in scenario.motion.items() if k != "pattern"}
    say("motion", 0.0)
    try:
        traj = patterns.PATTERNS[pattern](params, scenario.duration_s, rng)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    except (TypeError, KeyError, IndexError) as exc:
        # a value of the wrong shape, e.g. a number where the pattern wants [min, max]
        raise ScenarioError(
            f"[motion] pattern {pattern!r}: a value has the wrong type or shape ({exc!r}); "
            "see docs/simulator.md"
        ) from None
    imu_traj = traj
    if scenario.kind == "lab-stand":  # the head is fixed; the object moves (see patterns.lab_stand)
        yaw0, pitch0, roll0 = (
            float(a[0]) for a in rotations.to_euler(traj.quat_nb(np.array([0.0])))
        )
        imu_traj = patterns.static(
            {
                "position_m": [0.0, 0.0, 0.5],
                "yaw_deg": math.degrees(yaw0),
                "pitch_deg": math.degrees(pitch0),
                "roll_deg": math.degrees(roll0),
            },
            scenario.duration_s,
            rng,
        )

    site = scenario.site
    g_n = earth.gravity_n(site.latitude, site.altitude_m)
    w_ie_true = earth.rotate_true_to_site(earth.earth_rate_n(site.latitude), site.azimuth)
    b_true = (
        earth.geomagnetic_field_n(site.latitude, site.longitude, site.altitude_m, site.date)
        if site.date
        else np.array([0.0, 20.0, -45.0])
    )
    b_earth_n = earth.rotate_true_to_site(b_true, site.azimuth)

    specs, parts = _parts(scenario, rng, markers_n)
    head = headmod.build_head(scenario.head)

    # --- IMU -----------------------------------------------------------------------------------
    say("imu", 0.1)
    spec = sensors.IMU_PRESETS.get(scenario.imu.preset)
    if spec is None:
        raise ScenarioError(
            f"[imu] preset = {scenario.imu.preset!r}; known: {sorted(sensors.IMU_PRESETS)}"
        )
    imu_clock = sensors.ClockSpec(
        scenario.imu.rate_hz, scenario.imu.drift_ppm, scenario.imu.jitter_s
    )
    t_imu = imu_clock.sample_times(0.0, scenario.duration_s, rng)
    lever_b = np.asarray(scenario.imu.lever_arm_m, float)
    quat_bi = rotations.quat_normalize(np.asarray(scenario.imu.rotation, float))
    r_ib = rotations.as_matrix(quat_bi).T
    kin = imu_kinematics(
        imu_traj, t_imu, lever_b, g_n, w_ie_true if scenario.imu.earth_rate else None
    )
    f_i = kin.specific_force_b @ r_ib.T
    w_i = kin.omega_b @ r_ib.T
    acc_truth = sensors.draw_triad(spec.accelerometer, device_rng, rng)
    gyro_truth = sensors.draw_triad(spec.gyroscope, device_rng, rng)
    mag_truth = sensors.draw_triad(spec.magnetometer, device_rng, rng)
    iron = sensors.draw_magnetometer(spec, device_rng)
    acc, _ = sensors.measure_triad(f_i, acc_truth, spec.accelerometer, scenario.imu.rate_hz, rng)
    gyro, _ = sensors.measure_triad(
        w_i,
        gyro_truth,
        spec.gyroscope,
        scenario.imu.rate_hz,
        rng,
        extra_bias=spec.gyroscope.g_sensitivity * f_i,
    )
    mag = None
    if scenario.imu.magnetometer:
        say("magnetometer", 0.2)
        # geometry relative to the objects: for a lab stand that is the carriage's trajectory
        r_nb = rotations.as_matrix(traj.quat_nb(t_imu))
        p_mag = traj.position_n(t_imu) + np.einsum("nij,j->ni", r_nb, lever_b)
        b_n = b_earth_n + _mag_distortion_n(parts, b_earth_n, p_mag)
        b_i = np.einsum("ij,nkj,nk->ni", r_ib, r_nb, b_n)
        b_i = b_i @ iron.soft_iron.T + iron.hard_iron
        mag, _ = sensors.measure_triad(b_i, mag_truth, spec.magnetometer, scenario.imu.rate_hz, rng)
    temperature = scenario.imu.temperature_c + 2.0 * (1 - np.exp(-t_imu / 120.0))
    imu = ImuData(t_imu, acc, gyro, mag, temperature)

    # --- detector ------------------------------------------------------------------------------
    detector = None
    dcfg = scenario.detector
    if dcfg.enabled and scenario.kind != "calibration":
        say("detector", 0.3)
        clock = sensors.ClockSpec(dcfg.rate_hz, dcfg.drift_ppm, dcfg.jitter_s, dcfg.latency_s)
        t_det = clock.sample_times(0.0, scenario.duration_s, rng)
        pos = traj.position_n(t_det)
        quat = traj.quat_nb(t_det)
        freqs = (head.config.frequency_hz, *dcfg.carriers_hz)
        chunks = np.array_split(np.arange(len(t_det)), max(1, len(t_det) // 5000))
        clean = np.zeros((len(freqs), len(t_det)), dtype=complex)
        for i, idx in enumerate(chunks):
            clean[:, idx] = detector_signals(head, parts, pos[idx], quat[idx], freqs)
            say("detector", 0.3 + 0.5 * (i + 1) / len(chunks))
        if scenario.soil is not None:
            soil = replace(scenario.soil, seed=scenario.seed)
            _, pitch, roll = rotations.to_euler(quat)
            for k, f in enumerate(freqs):
                head_f = head if k == 0 else headmod.at_frequency(head, f)
                table = soilmod.SoilResponseTable.for_head(head_f)
                clean[k] += soilmod.soil_signal(
                    table, soil, pos[:, 0], pos[:, 1], pos[:, 2], pitch, roll
                )
        n = len(t_det)
        channels = []
        for k in range(len(freqs)):
            drift = sensors.gauss_markov(
                rng, n, 1.0 / dcfg.rate_hz, dcfg.drift_v, dcfg.drift_correlation_s
            )
            noisy = clean[k] + drift[:, 0] + 1j * drift[:, 1]
            noisy += rng.normal(0, dcfg.noise_v, n) + 1j * rng.normal(0, dcfg.noise_v, n)
            re, _ = sensors.quantize_adc(noisy.real, dcfg.full_scale_v, dcfg.bits)
            im, _ = sensors.quantize_adc(noisy.imag, dcfg.full_scale_v, dcfg.bits)
            channels.append(re + 1j * im)
        detector = DetectorData(
            t_det + dcfg.latency_s,
            channels[0],
            carriers={float(f): c for f, c in zip(freqs[1:], channels[1:], strict=True)},
        )

    say("range", 0.85)
    soil_for_range = (
        replace(scenario.soil, seed=scenario.seed) if scenario.soil is not None else None
    )
    range_data = (
        _range(scenario, traj, soil_for_range, rng) if scenario.kind != "calibration" else None
    )

    inclinometer = None
    icfg = scenario.inclinometer
    if icfg.enabled:
        clock = sensors.ClockSpec(icfg.rate_hz, icfg.drift_ppm, icfg.jitter_s)
        t_inc = clock.sample_times(0.0, scenario.duration_s, rng)
        _, true_pitch, true_roll = rotations.to_euler(imu_traj.quat_nb(t_inc))
        pitch_m, roll_m = sensors.inclinometer_readings(
            true_pitch,
            true_roll,
            icfg.rate_hz,
            rng,
            noise_deg=icfg.noise_deg,
            range_deg=icfg.range_deg,
            resolution_deg=icfg.resolution_deg,
            response_s=icfg.response_s,
            transfer=icfg.transfer,
            cross_axis=icfg.cross_axis,
            null_sd_deg=icfg.null_sd_deg,
        )
        inclinometer = InclinometerData(t_inc, pitch_m, roll_m)

    say("truth", 0.9)
    truth = Truth(
        trajectory=TruthTrajectory(t_imu, traj.position_n(t_imu), traj.quat_nb(t_imu)),
        targets=tuple(truth_target(s) for s in specs),
        marker_passes=(
            _marker_passes(traj, markers_n, t_imu) if scenario.markers or markers_n else None
        ),
        sensor_errors=_sensor_errors(acc_truth, gyro_truth, mag_truth, iron),
    )
    config = SessionConfig(
        kind=scenario.kind,
        head=scenario.head,
        imu=ImuConfig(units="si", lever_arm_b=lever_b, quat_bi=quat_bi),
        range_sensors=scenario.range_sensors if range_data is not None else (),
        site=site,
    )
    references = {}
    for k, ref in enumerate(scenario.reference_passes):
        references[str(ref.get("name", f"pass{k + 1}"))] = simulate(
            _reference_scenario(scenario, ref, k)
        )
    session = Session(
        path=None,
        config=config,
        imu=imu,
        detector=detector,
        range=range_data,
        inclinometer=inclinometer,
        markers=scenario.markers,  # the declared markers, whatever the marker faults
        references=references,
        truth=truth,
    )
    if any(f.sensor != "marker" for f in scenario.faults):
        say("faults", 0.95)
        # a generator of their own, so the fault-free draws above stay as they were
        fault_rng = np.random.default_rng([scenario.seed, faultmod.FAULT_SEED_KEY])
        session = faultmod.apply_faults(
            session, scenario.faults, fault_rng, limits=faultmod.sensor_limits(scenario)
        )
    say("done", 1.0)
    return session


def _reference_scenario(parent: Scenario, ref: dict[str, object], k: int) -> Scenario:
    """A lab-stand pass from a ``[[reference_pass]]`` table of the parent scenario:
    ``marker = "ID"`` (one of the parent's markers, re-centred at the origin) or
    ``target = {kind, material, diameter_m, depth_m}``; ``speed_m_s``, ``height_m``,
    ``lateral_offset_m``, ``duration_s``."""
    markers: tuple = ()
    targets: tuple = ()
    if "marker" in ref:
        found = [m for m in parent.markers if m.id == ref["marker"]]
        if not found:
            raise ScenarioError(f"[[reference_pass]] #{k}: no marker {ref['marker']!r}")
        markers = (replace(found[0], easting=0.0, northing=0.0, axis=0.0),)
    elif "target" in ref:
        t = dict(ref["target"])  # type: ignore[call-overload]
        targets = (
            TargetSpec(
                str(t.get("id", "REF")),
                str(t.get("kind", "sphere")),
                str(t.get("material", "chrome-steel")),
                float(t.get("diameter_m", 0.025)),
                0.0,
                0.0,
                float(t.get("depth_m", 0.0)),
                bool(t.get("threat", False)),
            ),
        )
    else:
        raise ScenarioError(f"[[reference_pass]] #{k}: needs 'marker' or 'target'")
    speed = float(ref.get("speed_m_s", 0.2))  # type: ignore[arg-type]
    duration = float(ref.get("duration_s", 0.8 / speed))  # type: ignore[arg-type]
    motion = {
        "pattern": "lab-stand",
        "speed_m_s": speed,
        "height_m": float(ref.get("height_m", 0.09)),  # type: ignore[arg-type]
        "lateral_offset_m": float(ref.get("lateral_offset_m", 0.0)),  # type: ignore[arg-type]
        "start_m": -0.5 * speed * duration,
    }
    return replace(
        parent,
        name=f"{parent.name}-ref{k + 1}",
        kind="lab-stand",
        duration_s=duration,
        seed=parent.seed * 1000 + k + 1,
        motion=motion,
        markers=markers,
        targets=targets,
        random_targets=RandomTargets(),
        reference_passes=(),
        soil=None,
        faults=(),  # a lab measurement of the marker design, not of this survey
    )


def simulate_to(
    scenario: Scenario,
    out: Path,
    table_format: str = "parquet",
    overwrite: bool = False,
    progress: Progress | None = None,
) -> Session:
    """Simulate and write the session directory ``out`` (with ``truth/``).

    Injected faults are recorded in ``truth/faults.toml``: the scenario's ``[[fault]]``
    tables (:func:`sweepmap.sim.faults.fault_table`), which the session reader ignores.
    """
    from sweepmap.io.session import write_session

    session = simulate(scenario, progress)
    write_session(session, out, table_format=table_format, overwrite=overwrite)
    if scenario.faults:
        text = faultmod.faults_toml(scenario.faults)
        (Path(out) / "truth" / "faults.toml").write_text(text, encoding="utf-8")
    return session
