"""An incremental navigator: the causal error-state filter fed sample by sample (live mode).

It reuses the compiled filter of :mod:`sweepmap.navigation.filter` (``run_filter`` from any
state and epoch) and the aiding sources' control functions unchanged. Two estimates are kept:

* the **definitive** filter runs ``lag_s`` behind the newest IMU sample, in steps of
  ``control_period_s``: the aiding that needs a little future (a static period must last
  ``static_min_s``, a sweep turn is seen on both sides, the strapdown cubic needs one sample
  of look-ahead) is built on a window of the recent samples and fused at its own epoch, as in
  the offline filter;
* the **head** estimate is propagated from the definitive state to the newest sample, one
  strapdown and covariance step per arriving sample (no aiding): this is what the live
  display shows, at once.

Marker fixes arrive late (the imprint must be complete and detected); a fix at or before the
definitive epoch makes the filter *rewind* to the last checkpoint before the fix and run
forward again with it (checkpoints of the state, covariance and source bookkeeping every
control step, for ``history_s``), so every fix is fused at its own epoch.

Initialisation is that of :func:`sweepmap.navigation.run.prepare` (levelling, compass,
initial covariance) run on the samples buffered until the first static period has ended.

Clipped IMU runs are reconstructed as in the batch navigation
(:func:`sweepmap.navigation.screen.reconstruct_clipped`) just before the definitive filter
integrates them, ``lag_s`` behind the newest sample, so a run shorter than that has its
unclipped neighbours on both sides. The clipping rule sees the last ``clip_window_s`` of the
stream (a limit is a pile-up of readings at the stream's extreme value); the reconstruction's
error is the filter's extra process noise on that axis, as offline. The head estimate
integrates the readings as they came. Stuck and garbage samples are not screened live.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from sweepmap import rotations
from sweepmap.calibration.model import Calibration, apply_calibration
from sweepmap.navigation import filter as kf
from sweepmap.navigation.aiding.magnetometer import magnetometer_control
from sweepmap.navigation.aiding.markers import marker_control
from sweepmap.navigation.aiding.ranging import MAX_SENSORS, range_control
from sweepmap.navigation.aiding.rows import Rows, concatenate, empty_rows
from sweepmap.navigation.aiding.static import detect_static, static_control
from sweepmap.navigation.aiding.turns import turn_control
from sweepmap.navigation.config import SOURCES, NavigationConfig
from sweepmap.navigation.run import (
    Prepared,
    body_variance,
    coil_trajectory,
    noise_parameters,
    prepare,
)
from sweepmap.navigation.screen import clipped_components, reconstruct_clipped
from sweepmap.navigation.strapdown import N_ERROR, N_NOMINAL
from sweepmap.physics import earth
from sweepmap.types import (
    FloatArray,
    ImuData,
    MarkerFixes,
    MarkerSpec,
    NavTrajectory,
    RangeData,
    Session,
    SessionConfig,
)

#: no extra process noise (nothing reconstructed yet)
_NO_QX = np.zeros((0, 6))


@dataclass(frozen=True)
class OnlineEstimate:
    """The coil-centre estimate at the newest IMU sample.

    Attributes
    ----------
    time : float, s
    position_n : (3,) m -- coil centre (easting, northing, upward).
    velocity_n : (3,) m/s
    quat_nb : (4,) scalar-first
    position_sd_n : (3,) m -- 1-sigma.
    definitive_time : float, s -- the epoch the definitive (aided) filter has reached.
    """

    time: float
    position_n: FloatArray
    velocity_n: FloatArray
    quat_nb: FloatArray
    position_sd_n: FloatArray
    definitive_time: float


def _fixes_concat(items: list[MarkerFixes]) -> MarkerFixes | None:
    items = [f for f in items if len(f)]
    if not items:
        return None
    names = [k for k, v in items[0].__dict__.items() if v is not None]
    cols: dict[str, np.ndarray | None] = {}
    for name in items[0].__dict__:
        vals = [getattr(f, name) for f in items]
        if name in names and all(v is not None for v in vals):
            cols[name] = np.concatenate(vals)
        else:
            cols[name] = None
    return MarkerFixes(**cols)  # type: ignore[arg-type]


class OnlineNavigator:
    """Causal navigation of the coil centre from samples as they arrive.

    Parameters
    ----------
    config : SessionConfig
        Mounting (lever arm, IMU rotation), range sensors, site.
    markers : tuple of MarkerSpec
        The session's markers (marker height rows need their depth).
    calibration : Calibration, optional
        Applied to each IMU sample on arrival; its noise figures set the process noise.
    nav_config : NavigationConfig, optional
    lag_s : float
        How far the definitive filter runs behind the newest sample [s].
    control_period_s : float
        How often the definitive filter advances [s] (the aiding control runs then).
    window_s : float
        Samples before the definitive epoch the aiding control sees [s] (a sweep period and
        more, for the turn detector's tilt filter and the static detector's windows).
    init_max_s : float
        Longest wait for the end of the first static period before aligning anyway [s].
    history_s : float
        How far back a late marker fix can rewind the filter [s].
    clip_window_s : float
        Stream the clipping rule sees before each definitive step [s] (the module docstring).
    """

    def __init__(
        self,
        config: SessionConfig,
        markers: tuple[MarkerSpec, ...] = (),
        calibration: Calibration | None = None,
        nav_config: NavigationConfig | None = None,
        lag_s: float = 1.0,
        control_period_s: float = 0.25,
        window_s: float = 6.0,
        init_max_s: float = 10.0,
        history_s: float = 8.0,
        clip_window_s: float = 30.0,
    ) -> None:
        self.config = config
        self.markers = markers
        self.calibration = calibration
        self.nav_config = nav_config or NavigationConfig()
        self.lag_s = lag_s
        self.control_period_s = control_period_s
        self.window_s = window_s
        self.init_max_s = init_max_s
        self.history_s = history_s
        self.clip_window_s = clip_window_s
        if config.imu.units == "counts" and calibration is None:
            raise ValueError("the IMU is in raw counts: online navigation needs a calibration")
        self._r_bi = rotations.as_matrix(config.imu.quat_bi)
        self._cap = 0
        self.n = 0
        self._alloc(4096)
        self._range_t: list[float] = []
        self._range_v: list[FloatArray] = []
        self.prep_: Prepared | None = None
        self.k_def = 0
        self._x_def = np.zeros(N_NOMINAL)
        self._p_def = np.zeros((N_ERROR, N_ERROR))
        self._x_head = np.zeros(N_NOMINAL)
        self._p_head = np.zeros((N_ERROR, N_ERROR))
        self._last_fused = np.zeros(len(SOURCES))
        self._dist_last = np.zeros(MAX_SENSORS + 1)
        self._fixes: list[MarkerFixes] = []
        self._pending_rewind = False
        #: checkpoints (k, x, P, last_fused, dist_last) and the rows fused after each
        self._ckpts: deque[tuple[int, FloatArray, FloatArray, FloatArray, FloatArray]] = deque()
        self._rows_after: deque[tuple[Rows, dict[str, tuple[int, int]]]] = deque()
        #: fixes that came too late even for a rewind (older than the oldest checkpoint)
        self.late_fixes = 0
        self._t_late = -math.inf
        self.fused_per_source: dict[str, int] = {}
        self.rejected_per_source: dict[str, int] = {}
        self.rewinds = 0
        self._field_n: FloatArray | None = None
        self._rate_sd: FloatArray | None = None
        self._sds: tuple[FloatArray, FloatArray] | None = None
        # small reusable buffers of the per-sample head step
        self._h_nom = np.empty((2, N_NOMINAL))
        self._h_pd = np.empty((2, N_ERROR), np.float32)
        self._h_coil = np.empty((2, 3), np.float32)
        self._h_dx = np.empty((2, N_ERROR))
        self._ck_x = np.zeros((2, N_NOMINAL))
        self._ck_p = np.zeros((2, N_ERROR, N_ERROR))
        self._empty_p = np.zeros((1, N_ERROR, N_ERROR))
        self._no_rows = empty_rows()
        #: samples whose clipped components were reconstructed, and whether any was
        self.repaired_samples = 0
        self._any_qx = False

    # -- storage -----------------------------------------------------------------------------
    def _alloc(self, cap: int) -> None:
        def grow(old: np.ndarray | None, shape: tuple[int, ...], dtype: type = float) -> np.ndarray:
            new: np.ndarray = np.zeros(shape, dtype)
            if old is not None:
                new[: self.n] = old[: self.n]
            return new

        first = self._cap == 0
        g = (lambda name: None) if first else (lambda name: getattr(self, name))
        self.t = grow(g("t"), (cap,))
        self.gyro_b = grow(g("gyro_b"), (cap, 3))
        self.acc_b = grow(g("acc_b"), (cap, 3))
        self.mag_b = grow(g("mag_b"), (cap, 3))
        self.raw_acc = grow(g("raw_acc"), (cap, 3))
        self.raw_gyro = grow(g("raw_gyro"), (cap, 3))
        self.raw_mag = grow(g("raw_mag"), (cap, 3))
        self.raw_temp = grow(g("raw_temp"), (cap,))
        self.nom = grow(g("nom"), (cap, N_NOMINAL))
        self.pdiag = grow(g("pdiag"), (cap, N_ERROR), np.float32)
        self.coil = grow(g("coil"), (cap, 3), np.float32)
        self.dx = grow(g("dx"), (cap, N_ERROR))
        self.qx = grow(g("qx"), (cap, 6))
        self._cap = cap
        self._has_mag = getattr(self, "_has_mag", True)
        self._has_temp = getattr(self, "_has_temp", True)

    @property
    def initialised(self) -> bool:
        """Whether the initial alignment has been done."""
        return self.prep_ is not None

    # -- inputs ------------------------------------------------------------------------------
    def add_range(self, time: float, ranges: FloatArray) -> None:
        """A ground-distance reading (m per sensor, NaN = no return)."""
        self._range_t.append(float(time))
        self._range_v.append(np.asarray(ranges, float))

    def add_fixes(self, fixes: MarkerFixes) -> None:
        """Marker fixes found by the online detection (fused at their own epochs)."""
        if not len(fixes):
            return
        self._fixes.append(fixes)
        if self.initialised and float(np.min(fixes.time)) <= self.t[self.k_def]:
            self._pending_rewind = True

    def add_imu(
        self,
        time: float,
        acc_i: FloatArray,
        gyro_i: FloatArray,
        mag_i: FloatArray | None = None,
        temperature: float | None = None,
    ) -> OnlineEstimate | None:
        """Take one IMU sample (IMU axes, as read); return the estimate at it.

        Returns None until the initial alignment is done (and for a sample whose time does
        not increase, which is ignored).
        """
        if self.n and time <= self.t[self.n - 1]:
            return None
        if self.n == self._cap:
            self._alloc(2 * self._cap)
        i = self.n
        self.t[i] = time
        self.raw_acc[i] = acc_i
        self.raw_gyro[i] = gyro_i
        self._has_mag = self._has_mag and mag_i is not None
        self._has_temp = self._has_temp and temperature is not None
        if mag_i is not None:
            self.raw_mag[i] = mag_i
        if temperature is not None:
            self.raw_temp[i] = temperature
        acc, gyro, mag = np.asarray(acc_i, float), np.asarray(gyro_i, float), mag_i
        if self.calibration is not None:
            one = ImuData(
                np.array([time]),
                acc[None, :],
                gyro[None, :],
                None if mag_i is None else np.asarray(mag_i, float)[None, :],
                None if temperature is None else np.array([temperature]),
            )
            cal = apply_calibration(one, self.calibration)
            acc, gyro = cal.acc_i[0], cal.gyro_i[0]
            mag = None if cal.mag_i is None else cal.mag_i[0]
        r = self._r_bi
        self.acc_b[i] = r @ acc
        self.gyro_b[i] = r @ gyro
        if mag is not None:
            self.mag_b[i] = r @ np.asarray(mag, float)
        self.n += 1
        if not self.initialised:
            if not self._try_initialise():
                return None
            return self._estimate()
        if self._pending_rewind:
            self._rewind()
        if self.t[self.n - 1] - self.t[self.k_def] >= self.lag_s + self.control_period_s:
            self._advance()
        else:
            self._head_step()
        return self._estimate()

    # -- initialisation ----------------------------------------------------------------------
    def _window_session(self, a: int, b: int) -> Session:
        imu = ImuData(
            self.t[a:b].copy(),
            self.raw_acc[a:b].copy(),
            self.raw_gyro[a:b].copy(),
            self.raw_mag[a:b].copy() if self._has_mag else None,
            self.raw_temp[a:b].copy() if self._has_temp else None,
        )
        rng = self._range_data(float(self.t[a])) if b > a else None
        return Session(None, self.config, imu, None, rng, None, self.markers)

    def _range_data(self, t0: float = -math.inf) -> RangeData | None:
        """The range readings from ``t0`` on (None when there are none)."""
        if not self._range_t or not self.config.range_sensors:
            return None
        a = bisect.bisect_left(self._range_t, t0)
        if a >= len(self._range_t):
            return None
        vals = self._range_v[a:]
        k = min(len(v) for v in vals)
        return RangeData(np.array(self._range_t[a:]), np.array([v[:k] for v in vals]))

    def _try_initialise(self) -> bool:
        n = self.n
        if n < 8:
            return False
        span = self.t[n - 1] - self.t[0]
        if span < 1.0:
            return False
        # cheap check every ~0.1 s of samples: has the first static period ended?
        fs = (n - 1) / span
        if n % max(1, round(0.1 * fs)) and span < self.init_max_s:
            return False
        cfg = self.nav_config
        if self._sds is None:
            noise = noise_parameters(self.calibration, cfg)
            self._sds = (
                noise.gyro_noise_density * math.sqrt(fs),
                noise.acc_noise_density * math.sqrt(fs),
            )
        static = detect_static(self.t[:n], self.gyro_b[:n], self.acc_b[:n], *self._sds, cfg)
        first = np.flatnonzero(static)
        ended = len(first) > 0 and not static[n - 1]
        no_static_start = len(first) == 0 or first[0] >= fs
        if not (ended or (no_static_start and span >= 1.0 + self.lag_s) or span >= self.init_max_s):
            return False
        prep = prepare(self._window_session(0, n), None, self.calibration, cfg)
        self.prep_ = prep
        self._rate_sd = (
            np.full(3, cfg.static_rate_sd)
            if cfg.static_rate_sd
            else self._sds[0] * cfg.noise_margin
        )
        site = self.config.site
        if site is not None and site.date is not None:
            self._field_n = earth.rotate_true_to_site(
                earth.geomagnetic_field_n(
                    site.latitude, site.longitude, site.altitude_m, site.date
                ),
                site.azimuth,
            )
        self.k_def = 0
        self._x_def = prep.x0.copy()
        self._p_def = prep.p0.copy()
        self.nom[0] = prep.x0
        self.pdiag[0] = np.diag(prep.p0)
        kf.coil_variance(prep.x0, prep.p0, prep.lever_b, np.empty((3, 3)), self.coil, 0)
        self._last_fused = np.full(len(SOURCES), self.t[0])
        self._dist_last = np.full(MAX_SENSORS + 1, -np.inf)
        self._dist_last[MAX_SENSORS] = 0.0
        self._checkpoint()
        self._advance()
        return True

    # -- the filter --------------------------------------------------------------------------
    def _checkpoint(self) -> None:
        self._ckpts.append(
            (self.k_def, self._x_def.copy(), self._p_def.copy(), self._last_fused.copy(),
             self._dist_last.copy())
        )  # fmt: skip
        horizon = self.t[self.k_def] - self.history_s
        while len(self._ckpts) > 2 and self.t[self._ckpts[1][0]] < horizon:
            self._ckpts.popleft()
            self._rows_after.popleft()

    def _control_rows(self, k_from: int, k_to: int) -> Rows:
        """Aiding rows of the epochs ``(k_from, k_to]`` from a window of recent samples."""
        assert self.prep_ is not None
        cfg = self.nav_config
        n = self.n
        fs = (n - 1) / (self.t[n - 1] - self.t[0])
        a = max(0, k_from - round(self.window_s * fs))
        t = self.t[a:n]
        gyro, acc = self.gyro_b[a:n], self.acc_b[a:n]
        assert self._sds is not None and self._rate_sd is not None
        static = detect_static(t, gyro, acc, *self._sds, cfg)
        tables: list[Rows] = []
        if cfg.use_markers:
            tables += list(marker_control(_fixes_concat(self._fixes), t, cfg, self.markers))
        if cfg.use_static:
            tables += list(static_control(static, t, gyro, self._rate_sd, cfg))
        if cfg.use_turn_zupt:
            tables.append(turn_control(t, gyro, acc, static, cfg, self.prep_.rate_bias_b))
        if cfg.use_range:
            tables.append(range_control(self._range_data(t[0]), self.config.range_sensors, t, cfg))
        if cfg.use_magnetometer and self._has_mag:
            tables.append(magnetometer_control(t, self.mag_b[a:n], self._field_n, cfg))
        rows = concatenate(tables)
        if not len(rows):
            return rows
        epoch = rows.epoch + a
        keep = (epoch > k_from) & (epoch <= k_to)
        return Rows(epoch[keep], rows.group[keep], rows.source[keep], rows.kind[keep],
                    rows.z[keep], rows.r[keep], rows.par[keep], rows.time[keep])  # fmt: skip

    def _run(
        self, k_from: int, k_to: int, x: FloatArray, p: FloatArray, rows: Rows
    ) -> dict[str, tuple[int, int]]:
        """The definitive filter from the state (x, p) at ``k_from`` to ``k_to``, in place."""
        prep = self.prep_
        assert prep is not None
        n = self.n
        m = len(rows)
        status = np.full(m, kf.NOT_USED, np.int64)
        tel = np.full((m, 3), np.nan)
        r_epoch = np.zeros(kf.MAX_RESETS, np.int64)
        r_source = np.zeros(kf.MAX_RESETS, np.int64)
        r_dx = np.zeros((kf.MAX_RESETS, N_ERROR))
        n_resets = np.zeros(1, np.int64)
        kf.run_filter(
            self.t[:n], self.gyro_b[:n], self.acc_b[:n], prep.gravity_n, prep.earth_rate_n,
            prep.lever_b, prep.qc, self._qx(), prep.corr_len, x, p, k_from, k_to, 0, rows.epoch,
            rows.group, rows.source, rows.kind, rows.z, rows.r, rows.par, prep.gates,
            prep.timeouts, False, status, tel, self._last_fused, self._dist_last, r_epoch,
            r_source, r_dx, n_resets, self.nom, self.pdiag, self.coil, self.dx, k_to,
            self._ck_x, self._ck_p, self._empty_p, self._empty_p, self._empty_p,
        )  # fmt: skip
        self._x_def = self.nom[k_to].copy()
        self._p_def = self._ck_p[1].copy()
        self.k_def = k_to
        counts: dict[str, tuple[int, int]] = {}
        for s_id in np.unique(rows.source):
            sel = rows.source == s_id
            counts[SOURCES[int(s_id)]] = (
                int(np.sum(status[sel] >= kf.FUSED)),
                int(np.sum(status[sel] == kf.REJECTED)),
            )
        self._count(counts, +1)
        return counts

    def _count(self, counts: dict[str, tuple[int, int]], sign: int) -> None:
        for name, (fused, rejected) in counts.items():
            self.fused_per_source[name] = self.fused_per_source.get(name, 0) + sign * fused
            self.rejected_per_source[name] = self.rejected_per_source.get(name, 0) + sign * rejected

    def _advance(self) -> None:
        """Move the definitive filter to ``lag_s`` behind the newest sample, then the head."""
        n = self.n
        target = int(np.searchsorted(self.t[:n], self.t[n - 1] - self.lag_s, side="right")) - 1
        target = min(target, n - 2)
        if target > self.k_def:
            self._repair_clipped(self.k_def, target)
            rows = self._control_rows(self.k_def, target)
            self._drop_used_fixes(target)
            counts = self._run(self.k_def, target, self._x_def, self._p_def, rows)
            self._rows_after.append((rows, counts))
            self._checkpoint()
        self._propagate_head()

    def _repair_clipped(self, k_from: int, k_to: int) -> None:
        """Reconstruct the clipped components of the samples ``(k_from, k_to]`` (raw, then
        calibrated and in body axes again) and set their extra process noise."""
        n = self.n
        a = int(np.searchsorted(self.t[:n], self.t[n - 1] - self.clip_window_s))
        lo, hi = max(k_from + 1, a), k_to + 1
        if hi <= lo:
            return
        t = self.t[a:n]
        usable = np.ones(t.size, dtype=bool)
        fixed, var = {}, {}
        for name, raw in (("acc", self.raw_acc[a:n]), ("gyro", self.raw_gyro[a:n])):
            # a clipped reading sits at its window's extreme value: most steps have none
            seg = raw[lo - a : hi - a]
            if not np.any((seg == raw.max(axis=0)) | (seg == raw.min(axis=0))):
                continue
            clipped = clipped_components(raw, t)
            if not clipped[lo - a : hi - a].any():
                continue
            values, v, failed = reconstruct_clipped(t, raw, clipped, usable)
            # a run without its neighbours yet (longer than the lag) is integrated as read
            keep = clipped.any(axis=1) & ~failed
            values[~keep] = raw[~keep]
            v[~keep] = 0.0
            fixed[name], var[name] = values[lo - a : hi - a], v[lo - a : hi - a]
        if not fixed:
            return
        acc = fixed.get("acc", self.raw_acc[lo:hi])
        gyro = fixed.get("gyro", self.raw_gyro[lo:hi])
        if self.calibration is not None:
            temp = self.raw_temp[lo:hi].copy() if self._has_temp else None
            cal = apply_calibration(
                ImuData(self.t[lo:hi].copy(), acc, gyro, None, temp), self.calibration
            )
            acc, gyro = cal.acc_i, cal.gyro_i
        self.acc_b[lo:hi] = acc @ self._r_bi.T
        self.gyro_b[lo:hi] = gyro @ self._r_bi.T
        zero = np.zeros((hi - lo, 3))
        self.qx[lo:hi, :3] = body_variance(
            var.get("acc", zero), self._r_bi, self.calibration, "accelerometer"
        )
        self.qx[lo:hi, 3:] = body_variance(
            var.get("gyro", zero), self._r_bi, self.calibration, "gyroscope"
        )
        repaired = np.any(self.qx[lo:hi] > 0.0, axis=1)
        self.repaired_samples += int(repaired.sum())
        self._any_qx = self._any_qx or bool(repaired.any())

    def _qx(self) -> FloatArray:
        return self.qx[: self.n] if self._any_qx else _NO_QX

    def _drop_used_fixes(self, k_to: int) -> None:
        # fixes stay available for a rewind within the history; older ones are dropped
        horizon = self.t[k_to] - self.history_s - self.window_s
        self._fixes = [f.select(f.time > horizon) for f in self._fixes]
        self._fixes = [f for f in self._fixes if len(f)]

    def _rewind(self) -> None:
        """Re-run the definitive filter from the last checkpoint before the earliest new fix."""
        self._pending_rewind = False
        fixes = _fixes_concat(self._fixes)
        if fixes is None or len(self._ckpts) < 2:
            return
        t_fix = float(np.min(fixes.time))
        # the earliest checkpoint still holds; fixes older than the history are too late
        idx = 0
        for j, ck in enumerate(self._ckpts):
            if self.t[ck[0]] < t_fix - 0.1:
                idx = j
        k0, x0, p0, lf0, dl0 = self._ckpts[idx]
        k_end = self.k_def
        if k0 >= k_end:
            return
        kept = list(self._rows_after)[idx:]
        kept_rows = [r for r, _ in kept]
        merged = concatenate(kept_rows) if kept_rows else empty_rows()
        # the marker rows are rebuilt (now with the late fixes); the others are kept as fused
        marker_sources = [SOURCES.index(s) for s in SOURCES if s.startswith("marker")]
        keep = ~np.isin(merged.source, marker_sources)
        others = Rows(merged.epoch[keep], merged.group[keep], merged.source[keep],
                      merged.kind[keep], merged.z[keep], merged.r[keep], merged.par[keep],
                      merged.time[keep])  # fmt: skip
        n = self.n
        t = self.t[:n]
        mk = concatenate(list(marker_control(fixes, t, self.nav_config, self.markers)))
        sel = (mk.epoch > k0) & (mk.epoch <= k_end)
        mk = Rows(mk.epoch[sel], mk.group[sel], mk.source[sel], mk.kind[sel], mk.z[sel],
                  mk.r[sel], mk.par[sel], mk.time[sel])  # fmt: skip
        rows = concatenate([others, mk])
        while len(self._ckpts) > idx + 1:
            self._ckpts.pop()
            self._rows_after.pop()
        self._last_fused = lf0.copy()
        self._dist_last = dl0.copy()
        # the re-run decides every row again: take back the counts of the blocks it replaces
        for _, c_old in kept:
            self._count(c_old, -1)
        self.late_fixes += int(np.sum((fixes.time <= self.t[k0]) & (fixes.time > self._t_late)))
        self._t_late = max(self._t_late, float(self.t[k0]))
        counts = self._run(k0, k_end, x0.copy(), p0.copy(), rows)
        self._rows_after.append((rows, counts))
        self._checkpoint()
        self.rewinds += 1

    def _propagate_head(self) -> None:
        """Head state: the definitive one propagated (no aiding) to the newest sample."""
        prep = self.prep_
        assert prep is not None
        n = self.n
        k0 = self.k_def
        if k0 >= n - 1:
            self._x_head, self._p_head = self._x_def.copy(), self._p_def.copy()
            return
        s = max(0, k0 - 2)
        m = n - s
        nom = np.empty((m, N_NOMINAL))
        pd = np.empty((m, N_ERROR), np.float32)
        coil = np.empty((m, 3), np.float32)
        dx = np.empty((m, N_ERROR))
        self._filter_local(s, k0 - s, m - 1, self._x_def, self._p_def, nom, pd, coil, dx)
        self.nom[k0 + 1 : n] = nom[k0 - s + 1 :]
        self.pdiag[k0 + 1 : n] = pd[k0 - s + 1 :]
        self.coil[k0 + 1 : n] = coil[k0 - s + 1 :]
        self._x_head = nom[m - 1].copy()
        self._p_head = self._ck_p[1].copy()

    def _head_step(self) -> None:
        n = self.n
        self._filter_local(
            n - 2, 0, 1, self._x_head, self._p_head, self._h_nom, self._h_pd, self._h_coil,
            self._h_dx,
        )  # fmt: skip
        self._x_head = self._h_nom[1].copy()
        self._p_head = self._ck_p[1].copy()
        self.nom[n - 1] = self._h_nom[1]
        self.pdiag[n - 1] = self._h_pd[1]
        self.coil[n - 1] = self._h_coil[1]

    def _filter_local(
        self,
        s: int,
        k_begin: int,
        k_end: int,
        x: FloatArray,
        p: FloatArray,
        nom: FloatArray,
        pd: np.ndarray,
        coil: np.ndarray,
        dx: FloatArray,
    ) -> None:
        """Prediction only over local epochs ``k_begin..k_end`` of the samples from ``s``."""
        prep = self.prep_
        assert prep is not None
        e = self._no_rows
        n = self.n
        lf = self._last_fused.copy()
        dl = self._dist_last.copy()
        z1 = np.zeros(1, np.int64)
        kf.run_filter(
            self.t[s:n], self.gyro_b[s:n], self.acc_b[s:n], prep.gravity_n, prep.earth_rate_n,
            prep.lever_b, prep.qc, self._qx()[s:], prep.corr_len, x, p, k_begin, k_end, 0,
            e.epoch, e.group, e.source, e.kind, e.z, e.r, e.par, prep.gates, prep.timeouts, False,
            np.zeros(0, np.int64), np.zeros((0, 3)), lf, dl, z1, z1, np.zeros((1, N_ERROR)),
            np.zeros(1, np.int64), nom, pd, coil, dx, k_end, self._ck_x, self._ck_p,
            self._empty_p, self._empty_p, self._empty_p,
        )  # fmt: skip

    # -- outputs -----------------------------------------------------------------------------
    def _estimate(self) -> OnlineEstimate:
        assert self.prep_ is not None
        k = self.n - 1
        x = self.nom[k]
        r = rotations.as_matrix(x[6:10])
        lever = self.prep_.lever_b
        w_b = self.gyro_b[k] - x[13:16]
        return OnlineEstimate(
            time=float(self.t[k]),
            position_n=x[0:3] - r @ lever,
            velocity_n=x[3:6] - r @ np.cross(w_b, lever),
            quat_nb=x[6:10].copy(),
            position_sd_n=np.sqrt(np.maximum(self.coil[k].astype(float), 0.0)),
            definitive_time=float(self.t[self.k_def]),
        )

    def trajectory(self, t0: float = -math.inf, t1: float = math.inf) -> NavTrajectory:
        """The coil-centre trajectory known so far between ``t0`` and ``t1``: definitive up to
        the definitive epoch, the head propagation after it."""
        n = self.n if self.initialised else 0
        a = int(np.searchsorted(self.t[:n], t0, side="left"))
        b = int(np.searchsorted(self.t[:n], t1, side="right"))
        sl = slice(a, b)
        lever = self.prep_.lever_b if self.prep_ is not None else np.zeros(3)
        return coil_trajectory(
            self.t[sl].copy(),
            self.nom[sl],
            self.pdiag[sl].astype(float),
            self.coil[sl].astype(float),
            self.gyro_b[sl],
            lever,
        )

    def window_session(self, t0: float, t1: float) -> Session:
        """The raw IMU samples (as read) and range readings between ``t0`` and ``t1``."""
        a = int(np.searchsorted(self.t[: self.n], t0, side="left"))
        b = int(np.searchsorted(self.t[: self.n], t1, side="right"))
        s = self._window_session(a, b)
        rng = s.range
        if rng is not None:
            sel = (rng.time >= t0) & (rng.time <= t1)
            rng = RangeData(rng.time[sel], rng.ranges[sel]) if sel.any() else None
        return replace(s, range=rng)
