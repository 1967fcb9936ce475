"""Marker detection, identification and localisation (thesis sections 5.1.3-5.1.4).

Processing of the complex detector signal ``z(t) = re + i im`` alone (re and im
together; steel and aluminium differ in sign, :data:`sweepmap.conventions.DETECTOR_SIGN_NOTE`):

1. **Noise**: ``sigma`` per component from a low quantile of the absolute second difference
   (:func:`estimate_noise`), insensitive to the slow soil signal, the drift and the imprints.
2. **Matched filter**: every marker, both pass directions and a geometric grid of speeds give a
   template ``T(v tau)`` from the bank (:mod:`sweepmap.markers.templates`; nominal height and
   lateral offset); the score is the normalised correlation ``Re<T, z> / (|T| |z|)`` after
   removing a local linear baseline (soil, drift) from both over the template's support, so a
   score of 1 is a perfect match with a positive real gain.
3. **Candidates**: local maxima of the best score above ``min_score``, at least
   ``min_separation_s`` apart.
4. **Fit** (variable projection, :func:`scipy.optimize.least_squares`): for the best
   hypotheses (marker, direction) of each candidate, the transit time ``t0``, signed
   along-axis speed ``v``, acceleration, height, lateral offset, roll and yaw are fitted, the
   complex gain and a complex linear baseline solved linearly inside; the model is the
   compiled field-grid imprint (:mod:`sweepmap.markers.kernel`).
5. **Identification and rejection**: the hypothesis with the smallest residual wins; a
   candidate is rejected when its peak imprint is below the amplitude floor (the thesis' 0.2 V,
   raised to ``noise_floor_factor`` sigma when the measured noise is larger), its reduced
   chi-square exceeds ``max_chi2``, its gain is off (``gain_range``, ``max_gain_phase``), or the
   residual margin to the second hypothesis is below ``min_margin`` (in units of sigma^2).
6. **Uncertainty**: the covariance ``sigma^2 (J^T J)^-1`` of the projected Jacobian (the
   Cramer-Rao bound of the fit model under white noise), scaled up by ``sqrt(chi2)`` when the
   residual exceeds the noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.signal import fftconvolve

from sweepmap.markers import kernel, model
from sweepmap.markers.latency import LatencyEstimate
from sweepmap.markers.templates import PhysicsTemplates, TemplateBank
from sweepmap.types import MarkerFixes, MarkerSpec, NavTrajectory, Session

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Progress = Callable[[str, float], None]

#: Fitted parameter names, in order.
PARAM_NAMES = ("t0", "speed", "acceleration", "height", "lateral", "roll", "yaw")


@dataclass(frozen=True)
class MarkerConfig:
    """Settings of the markers stage (defaults from the thesis where it gives them).

    Attributes
    ----------
    amplitude_floor_v : float, V
        Minimum peak imprint amplitude (thesis section 5.1.4: 0.2 V, twice the 0.1 V
        environmental perturbation).
    noise_floor_factor : float
        The floor is raised to this many noise sigmas when the measured noise is larger.
    speeds_m_s : (min, max, count)
        Geometric speed grid of the matched filter [m/s].
    mf_height_m, mf_lateral_m : float, m
        Bank node used by the matched filter.
    min_score : float
        Matched-filter score of a candidate.
    min_separation_s : float, s
        Minimum spacing of candidates.
    hypotheses : int
        (marker, direction) hypotheses fitted per candidate.
    max_chi2 : float
        Largest reduced chi-square of an accepted fit.
    min_margin : float
        Smallest residual difference to the second hypothesis, in sigma^2.
    gain_range : (lo, hi)
        Accepted modulus of the fitted complex gain.
    max_gain_phase : float, rad
        Accepted phase of the fitted gain.
    max_height_m, max_lateral_m, max_tilt : float
        Bounds of the fit (m, m, rad).
    gain_sd : float
        Prior sd of the complex gain of the (absolute) templates about 1.
    sd_along_floor_m : float, m
        Added in quadrature to the fitted along-track sd (template model error).
    segment_pad_m : float, m
        Motion-prior path: the spatial matched filter of each pass runs this far past the
        pass's ends (the end values held), so that a marker passed just before a sweep turn,
        whose imprint the pass holds only in part, still gives a candidate. Measured on 10
        pinpoint sessions of 120 s (physics templates, the unaided prior): 0 -> 0.1 m raised
        the recall of in-range passes from 97.1 to 99.4 % (most misses had been such passes),
        false fixes unchanged (1.0 per 10 min); 0.15 and 0.2 m gave the same recall.
    motion_min_margin : float, sigma^2
        Motion-prior path: the residual of the runner-up marker hypothesis must exceed the
        winner's by this much, divided by ``max(1, chi2)`` of the winner (twice the log
        likelihood ratio in units of the fit's own residual scatter; 15 is a ratio of about
        1800). Set with converged fits of both hypotheses on 12 sessions of 120 s (pinpoint
        seeds 101-112, unaided prior, physics templates; not the benchmark's seeds). Of the
        candidates that passed every other test, 1635 were right identities and none wrong
        (with learned templates one, at a margin of 0.1). 809 of the 810 in-range passes
        passed at 15, 802 at 25. The 52 candidates that matched no marker pass (reduced
        chi-square 1.3-2.9, against 0.6-1.3 for right identities) passed the raw margin 36
        times at 15 and 22 at 25, the scaled one 14 times at 15. One such on pinpoint seed 19,
        at the session's first pass (chi2 2.6, margin 18.7), had pulled the navigation 0.3 m
        off (docs/markers.md). Before the motion fit's active set (kernel.py) the runner-up
        often stopped unconverged at a bound, and the raw margin was 25.
    dv_sd_m_s, dv_sd_floor_m_s : float, m/s
        Motion-prior path: the prior sd of the window's along-track velocity error is the
        prior's own velocity sd along the marker axis at the candidate, with
        ``dv_sd_floor_m_s`` in quadrature, at most ``dv_sd_m_s``. The unaided prior knows the
        speed of a sweep to about 1 % (0.010 m/s sd against 0.008-0.010 m/s RMS error,
        pinpoint seeds 101-102); with a fixed 0.05 m/s the imprint's spatial scale, which the
        discs' pitch measures only coarsely, moves a speed the prior had right. The default
        floor equals the cap, i.e. the fixed 0.05 m/s: with a floor of 0.01 m/s (pinpoint
        seeds 101-112, 120 s, unaided prior, physics templates) the speed error fell 4.7 ->
        2.4-2.6 % RMS and the along-track RMSE 8.4 -> 7.7 and 7.6 -> 6.7 mm, recall unchanged
        or better, but the navigation's sigma is then dishonest with a marker missing (86.9 %
        of epochs within 3 sigma: more fixes, whose lateral errors repeat pass after pass),
        and with the loose-row factor that mends it, for a false marker and a gyroscope hang
        (``NavigationConfig.marker_loose_variance_factor``; docs/markers.md).
    motion_speed_sd_floor_rel : float
        Motion-prior path: relative sd added in quadrature to the fitted transit speed's sd
        (the window's constant velocity error is a model, the prior's velocity varies inside
        it). Measured on 10 pinpoint sessions of 120 s (719 in-range fixes): speed error
        3.8 % RMS, error over the fit's own sd 2.04 RMS. With 3 % the navigation's marker
        speed is weighted by its measured error (pinpoint seeds 1-10: horizontal RMSE 17.0 ->
        15.6 mm, NEES in band filtered 87 -> 91 %). With the velocity prior at a 0.01 m/s
        floor the error over sd is 2.09 RMS without it and 1.03 with 2 % (seeds 101-108,
        554 fixes).
    estimate_latency : bool
        Motion-prior path: estimate the detector's time-stamp latency left in the fixes from
        the survey (:func:`sweepmap.markers.latency.residual_latency`) and subtract it from
        their times.
    latency_knot_s : float, s
        Knot spacing of the prior's drift in that estimate.
    latency_prior_sd_s, learned_latency_prior_sd_s : float, s
        Prior sd of that latency with physics templates (which know none: detectors' ADC
        and demodulation filters delay by a few to some tens of ms) and with templates
        learned from reference passes (which fitted the lab stand's, to about 1 ms).
    motion_max_dv_sigmas : float
        Motion-prior path: largest fitted along-track velocity error ``|dv_along|`` of an
        accepted fit, in units of its prior ``dv_sd_m_s``. A fit that needs the prior's speed
        changed by 0.5 m/s fits something else than the marker passing at the prior's
        motion; measured on 10 pinpoint sessions: right fits |dv| <= 0.18 m/s (3.6 sigma),
        the three wrong fixes that passed every other test 0.47-0.48 m/s (docs/markers.md).
    """

    amplitude_floor_v: float = 0.2
    noise_floor_factor: float = 20.0
    speeds_m_s: tuple[float, float, int] = (0.15, 2.0, 18)
    mf_height_m: float = 0.10
    mf_lateral_m: float = 0.03
    min_score: float = 0.4
    min_separation_s: float = 0.25
    hypotheses: int = 2
    max_chi2: float = 6.0
    min_margin: float = 50.0
    gain_range: tuple[float, float] = (0.5, 2.0)
    max_gain_phase: float = math.radians(30.0)
    max_height_m: float = 0.20
    max_lateral_m: float = 0.12
    max_tilt: float = math.radians(25.0)
    sd_along_floor_m: float = 0.001
    gain_sd: float = 0.05
    # --- the motion-prior path (``detect_markers(..., motion=...)``; markers/motion.py) ---
    resample_step_m: float = 0.005
    segment_pad_m: float = 0.1
    template_half_m: float = 0.20
    window_half_m: float = 0.18
    min_pass_speed_m_s: float = 0.1
    min_separation_m: float = 0.15
    motion_min_score: float = 0.5
    min_window_samples: int = 10
    prior_gate_sigmas: float = 0.0
    prior_gate_min_m: float = 0.5
    range_height: bool = True
    dv_across_sd_m_s: float = 0.3
    lateral_start_m: float = 0.03
    dv_sd_m_s: float = 0.05
    dv_sd_floor_m_s: float = 0.05
    height_sd_m: float = 0.01
    motion_gain_sd: float = 0.1
    baseline_order: int = 2
    max_iter: int = 30
    motion_max_chi2: float = 3.0
    motion_max_dv_sigmas: float = 6.0
    motion_speed_sd_floor_rel: float = 0.03
    motion_min_margin: float = 15.0
    lateral_sign_margin: float = 25.0
    motion_sd_along_floor_m: float = 0.0005
    sd_across_floor_m: float = 0.002
    motion_amplitude_floor_v: float = 0.15
    motion_noise_floor_factor: float = 8.0
    estimate_latency: bool = True
    latency_knot_s: float = 10.0
    latency_prior_sd_s: float = 0.02
    learned_latency_prior_sd_s: float = 0.001


@dataclass(frozen=True)
class Detection:
    """Diagnostics of one fitted candidate.

    Attributes
    ----------
    accepted : bool
    reason : str -- why it was rejected ("" when accepted).
    marker_id : str -- best hypothesis.
    runner_up : str -- second hypothesis ("" when none), e.g. ``"M2-"``.
    mf_time, mf_score, mf_speed : float -- matched-filter peak (s, -, m/s).
    params : (7,) float -- fitted ``PARAM_NAMES`` (s, m/s, m/s^2, m, m, rad, rad).
    sd : (7,) float -- their 1-sigma (scaled by ``sqrt(chi2)`` when above 1).
    crb_time : float, s -- Cramer-Rao bound of ``t0`` for white noise of the measured sigma
        (the unscaled ``(J^T J)^-1``).
    gain : complex -- fitted complex gain (1 for a perfect template).
    chi2 : float -- reduced chi-square of the best fit.
    margin : float -- residual difference to the runner-up [sigma^2].
    score : float -- ``1 - RSS / TSS`` of the best fit (0-1).
    amplitude : float, V -- peak of the fitted imprint.
    window : (2,) float, s -- fitted time span.
    motion : MotionFit or None -- the motion-model fit (``markers/motion.py``) when a motion
        prior was given; then ``params`` holds ``(t_transit, speed, 0, height, lateral, 0, 0)``.
    """

    accepted: bool
    reason: str
    marker_id: str
    runner_up: str
    mf_time: float
    mf_score: float
    mf_speed: float
    params: FloatArray
    sd: FloatArray
    crb_time: float
    gain: complex
    chi2: float
    margin: float
    score: float
    amplitude: float
    window: FloatArray
    motion: Any = None


@dataclass(frozen=True)
class MarkerDetection:
    """Result of :func:`detect_markers`.

    Attributes
    ----------
    fixes : MarkerFixes -- accepted detections (navigation input).
    detections : tuple of Detection -- every fitted candidate, accepted or not, in time order.
    noise_v : float, V -- measured noise sigma per component.
    amplitude_floor_v : float, V -- the floor applied.
    n_candidates : int -- matched-filter candidates.
    bank : TemplateBank -- the templates used.
    latency : LatencyEstimate or None -- the time-stamp latency estimated from the survey and
        already subtracted from the fixes' and detections' times (motion-prior path; the
        bank's own ``latency_s`` comes on top of it).
    """

    fixes: MarkerFixes
    detections: tuple[Detection, ...]
    noise_v: float
    amplitude_floor_v: float
    n_candidates: int
    bank: TemplateBank = field(repr=False)
    latency: LatencyEstimate | None = None

    @property
    def rejected(self) -> tuple[Detection, ...]:
        """The fitted candidates that were rejected."""
        return tuple(d for d in self.detections if not d.accepted)


#: 20th percentile of |N(0, 1)|.
_Q20_HALF_NORMAL = 0.2533


def estimate_noise(signal: ComplexArray) -> float:
    """Noise sigma [V] per component, from the 20th percentile of the absolute second
    difference of re and im (``sd = sigma sqrt(6)`` for white noise); the low quantile keeps
    the imprints of markers and targets, which fill much of a pinpoint recording, out."""
    d = np.diff(np.asarray(signal, complex), 2)
    x = np.abs(np.concatenate([d.real, d.imag]))
    return float(np.quantile(x, 0.2) / (_Q20_HALF_NORMAL * math.sqrt(6.0)))


def _disc_terms(
    bank: TemplateBank, mk: MarkerSpec
) -> tuple[FloatArray, ComplexArray, ComplexArray]:
    discs = mk.discs
    tens = [model.disc_tensor(m, mk.disc_diameter_m, bank.head.frequency_hz) for m in discs]
    a = np.array([t[0, 0] for t in tens], complex)
    d = np.array([t[2, 2] - t[0, 0] for t in tens], complex)
    return model.disc_offsets(len(discs), mk.pitch_m), a, d


def _empty_fixes() -> MarkerFixes:
    z = np.zeros(0)
    return MarkerFixes(z, np.array([], dtype=str), np.zeros((0, 2)), z, z, z, z, z, z, z, z, z)


class _Fitter:
    """Variable-projection least squares of one hypothesis on one window.

    Nonlinear parameters: ``PARAM_NAMES`` and, for an interfering object (a target near the
    marker, modelled as a small isotropic dipole), its along-axis offset, its depth below the
    disc tops and its lateral offset (m). Linear: the complex gains of the marker and of the
    object imprint and a complex linear baseline.
    """

    def __init__(self, bank: TemplateBank, mk: MarkerSpec, sigma: float, gain_sd: float) -> None:
        self.off, self.ca, self.cd = _disc_terms(bank, mk)
        self.grid = bank.grid
        self.sigma = sigma
        self.gain_sd = gain_sd
        self.one = np.ones(1, complex)
        self.zero = np.zeros(1, complex)

    def imprint(self, tau: FloatArray, p: FloatArray) -> ComplexArray:
        g = self.grid
        return kernel.grid_imprint(
            tau, p, self.off, self.ca, self.cd, g.origin, g.step, g.products, g.scale
        )

    def object_imprint(self, tau: FloatArray, theta: FloatArray) -> ComplexArray:
        g = self.grid
        p = np.array([theta[1], theta[2], theta[3] + theta[8], theta[9], theta[5], theta[6]])
        return kernel.grid_imprint(
            tau,
            p,
            np.array([theta[7]]),
            self.one,
            self.zero,
            g.origin,
            g.step,
            g.products,
            g.scale * 1e-7,
        )

    def solve(
        self, t: FloatArray, z: ComplexArray, theta: FloatArray
    ) -> tuple[ComplexArray, ComplexArray, ComplexArray]:
        """Linear part: returns (residual, beta, marker imprint) for nonlinear ``theta``."""
        tau = t - theta[0]
        m = self.imprint(tau, theta[1:7])
        a = np.column_stack([m, self.object_imprint(tau, theta), np.ones_like(tau), tau])
        # prior on the marker gain (the templates are absolute): one extra row
        w = self.sigma / self.gain_sd
        a_aug = np.vstack([a, [w, 0.0, 0.0, 0.0]])
        beta = np.linalg.lstsq(a_aug, np.append(z, w), rcond=None)[0]
        res = np.append(z - a @ beta, w * (1.0 - beta[0]))
        return res, beta, m

    def residual(self, theta: FloatArray, t: FloatArray, z: ComplexArray) -> FloatArray:
        r = self.solve(t, z, theta)[0] / self.sigma
        return np.concatenate([r.real, r.imag])


@dataclass
class _Fit:
    key: str
    theta: FloatArray
    cov: FloatArray
    rss: float
    tss: float
    n: int
    gain: complex
    amplitude: float


N_PARAMS = 10


def _fit(
    fitter: _Fitter,
    key: str,
    t: FloatArray,
    z: ComplexArray,
    theta0: FloatArray,
    cfg: MarkerConfig,
) -> _Fit:
    """Fit one hypothesis; ``theta0`` holds the 7 marker parameters."""
    sign = 1.0 if theta0[1] > 0 else -1.0
    vlo, vhi = sorted((sign * 0.1, sign * 2.5))
    lo = np.array([theta0[0] - 0.15, vlo, -8.0, 0.03, 0.0, -cfg.max_tilt, -0.4, -0.6, 0.0, -0.15])
    hi = np.array(
        [
            theta0[0] + 0.15,
            vhi,
            8.0,
            cfg.max_height_m,
            cfg.max_lateral_m,
            cfg.max_tilt,
            0.4,
            0.6,
            0.2,
            0.15,
        ]
    )
    # start of the interfering object: the best of a coarse grid of offsets
    best = (np.inf, 0.0)
    for o in np.arange(-0.45, 0.451, 0.05):
        th = np.concatenate([theta0, [o, 0.04, 0.0]])
        r = fitter.solve(t, z, th)[0]
        rss = float(np.sum(np.abs(r) ** 2))
        if rss < best[0]:
            best = (rss, o)
    x0 = np.clip(np.concatenate([theta0, [best[1], 0.04, 0.0]]), lo + 1e-9, hi - 1e-9)
    sol = least_squares(
        fitter.residual,
        x0,
        bounds=(lo, hi),
        args=(t, z),
        x_scale=np.array([0.002, 0.05, 0.5, 0.01, 0.02, 0.05, 0.05, 0.02, 0.01, 0.02]),
        method="trf",
        max_nfev=300,
    )
    res, beta, m = fitter.solve(t, z, sol.x)
    jac = sol.jac  # residuals are in units of sigma: cov = (J^T J)^-1
    cov = np.linalg.pinv(jac.T @ jac)
    zc = z - z.mean()
    res = res[:-1]
    rss = float(np.sum(np.abs(res) ** 2)) / fitter.sigma**2
    tss = float(np.sum(np.abs(zc) ** 2)) / fitter.sigma**2
    return _Fit(
        key, sol.x, cov, rss, tss, len(t), complex(beta[0]), float(np.max(np.abs(beta[0] * m)))
    )


def _matched_filter(
    bank: TemplateBank, t: FloatArray, z: ComplexArray, cfg: MarkerConfig
) -> tuple[FloatArray, NDArray[np.int64], FloatArray, list[tuple[str, int]]]:
    """Best score per sample, the index of its template, the speed grid and the template keys
    ``(marker id, direction)``; scores are NaN where the template does not fit in the signal."""
    dt = float(np.median(np.diff(t)))
    lo, hi, n = cfg.speeds_m_s
    speeds = np.geomspace(lo, hi, int(n))
    keys = [(mid, d) for mid in bank.templates for d in (1, -1)]
    best = np.full(len(z), -np.inf)
    which = np.zeros(len(z), dtype=np.int64)
    z2 = np.abs(z) ** 2
    c1 = np.concatenate([[0.0], np.cumsum(z2)])
    cz = np.concatenate([[0.0], np.cumsum(z)])
    s = bank.s
    tmpls = {
        mid: bank.template(mid, cfg.mf_height_m, cfg.mf_lateral_m, 0.0) for mid in bank.templates
    }
    half = 0.0
    for tmpl in tmpls.values():
        amp = np.abs(tmpl)
        support = s[amp > 0.02 * amp.max()]
        half = max(half, abs(support[0]), abs(support[-1]))
    for iv, v in enumerate(speeds):
        k = max(2, math.ceil(half / (v * dt)))
        if 2 * k + 1 > len(z):
            continue
        for ik, (mid, d) in enumerate(keys):
            tmpl = tmpls[mid]
            tau = np.arange(-k, k + 1) * dt
            tt = np.interp(d * v * tau, s, tmpl.real) + 1j * np.interp(d * v * tau, s, tmpl.imag)
            if ik == 0:
                # local linear baseline of the signal over windows of this length
                w = 2 * k + 1
                ramp = tau / np.sqrt(np.sum(tau**2))
                sum2 = c1[w:] - c1[:-w]
                sum1 = cz[w:] - cz[:-w]
                proj = fftconvolve(z, ramp[::-1], mode="valid")
                energy = sum2 - np.abs(sum1) ** 2 / w - np.abs(proj) ** 2
                energy = np.maximum(energy, 1e-30)
            # template orthogonal to [1, tau]
            tt = tt - tt.mean()
            tt = tt - ramp * np.sum(ramp * tt)
            tn = tt / np.linalg.norm(tt)
            corr = fftconvolve(z, np.conj(tn)[::-1], mode="valid")
            score = corr.real / np.sqrt(energy)
            seg = best[k : len(z) - k]
            better = score > seg
            seg[better] = score[better]
            which[k : len(z) - k][better] = iv * len(keys) + ik
    return best, which, speeds, keys


def detect_markers(
    session: Session,
    *,
    templates: TemplateBank | None = None,
    config: MarkerConfig | None = None,
    progress: Progress | None = None,
    motion: NavTrajectory | None = None,
) -> MarkerDetection:
    """Detect, identify and localise the marker passes of a session.

    Parameters
    ----------
    session : Session
        Needs ``detector`` and ``markers``; truth is never read.
    templates : TemplateBank, optional
        Default: :class:`~sweepmap.markers.templates.PhysicsTemplates` for the session's
        ``[head]`` and markers.
    config : MarkerConfig, optional
    progress : callable(step, fraction), optional
    motion : NavTrajectory, optional
        A preliminary trajectory (the navigation without marker fixes). When given, its
        attitude, height and relative motion drive the model (:mod:`sweepmap.markers.motion`);
        its absolute position is used only through a loose gate (``prior_gate_m``).

    Returns
    -------
    MarkerDetection
        ``fixes`` (:class:`~sweepmap.types.MarkerFixes`) and per-candidate diagnostics.

    Raises
    ------
    ValueError
        When the session has no detector stream or no markers.
    """
    cfg = config or MarkerConfig()
    say = progress or (lambda step, fraction: None)
    if session.detector is None or len(session.detector.time) < 10:
        raise ValueError("the session has no detector stream")
    if not session.markers:
        raise ValueError("the session has no markers (markers.toml)")
    bank = templates
    if bank is None:
        say("templates", 0.0)
        bank = PhysicsTemplates().fit(session.config.head, session.markers).bank_
    if motion is not None:
        from sweepmap.markers.motion import detect_with_motion

        return detect_with_motion(session, bank, cfg, motion, say)
    markers = {m.id: m for m in session.markers if m.id in bank.templates}
    t = np.asarray(session.detector.time, float) - bank.latency_s
    z = np.asarray(session.detector.signal, complex)
    sigma = max(estimate_noise(z), 1e-6)
    floor = max(cfg.amplitude_floor_v, cfg.noise_floor_factor * sigma)

    say("matched filter", 0.1)
    best, which, speeds, keys = _matched_filter(bank, t, z, cfg)
    dt = float(np.median(np.diff(t)))
    sep = max(1, round(cfg.min_separation_s / dt))
    cand = []
    order = np.argsort(-best)
    taken = np.zeros(len(z), dtype=bool)
    for i in order:
        if best[i] < cfg.min_score or not np.isfinite(best[i]):
            break
        if taken[i]:
            continue
        taken[max(0, i - sep) : i + sep + 1] = True
        cand.append(int(i))
    cand.sort()

    fitters = {mid: _Fitter(bank, mk, sigma, cfg.gain_sd) for mid, mk in markers.items()}
    dets: list[Detection] = []
    say("fit", 0.3)
    for ic, i in enumerate(cand):
        # hypotheses: best score of each (marker, direction) near the peak
        iv_best = which[i] // len(keys)
        v0 = float(speeds[iv_best])
        hyps = []
        for ik, (mid, d) in enumerate(keys):
            hyps.append((ik, mid, d))
        # rank the hypotheses by a quick correlation at the matched speed
        key_best = which[i] % len(keys)
        ranked = [keys[key_best]] + [k for j, k in enumerate(keys) if j != key_best]
        ranked = ranked[: max(1, cfg.hypotheses)]
        fits = []
        for mid, d in ranked:
            mk = markers[mid]
            half = (len(mk.discs) - 1) / 2 * mk.pitch_m + 0.2
            tw = half / v0
            sel = np.abs(t - t[i]) <= tw
            if sel.sum() < 12:
                continue
            theta0 = np.array([t[i], d * v0, 0.0, cfg.mf_height_m, cfg.mf_lateral_m, 0.0, 0.0])
            f = _fit(fitters[mid], f"{mid}{'+' if d > 0 else '-'}", t[sel], z[sel], theta0, cfg)
            fits.append((f, sel))
        say("fit", 0.3 + 0.7 * (ic + 1) / max(1, len(cand)))
        if not fits:
            continue
        fits.sort(key=lambda fs: fs[0].rss / fs[0].n)
        f, sel = fits[0]
        chi2 = f.rss / (2 * f.n - N_PARAMS - 8)
        margin = np.inf
        runner = ""
        if len(fits) > 1:
            f2 = fits[1][0]
            runner = f2.key
            # compare on the common normalisation (residual per sample times the best's n)
            margin = (f2.rss / f2.n - f.rss / f.n) * f.n
        reason = ""
        if f.amplitude < floor:
            reason = f"amplitude {f.amplitude:.3f} V < floor {floor:.3f} V"
        elif chi2 > cfg.max_chi2:
            reason = f"chi2 {chi2:.1f} > {cfg.max_chi2}"
        elif not (cfg.gain_range[0] <= abs(f.gain) <= cfg.gain_range[1]):
            reason = f"gain {abs(f.gain):.2f} outside {cfg.gain_range}"
        elif abs(np.angle(f.gain)) > cfg.max_gain_phase:
            reason = f"gain phase {math.degrees(np.angle(f.gain)):.0f} deg"
        elif margin < cfg.min_margin:
            reason = f"margin {margin:.1f} to {runner} < {cfg.min_margin}"
        sd = np.sqrt(np.clip(np.diag(f.cov)[:7], 0.0, None)) * max(1.0, math.sqrt(chi2))
        dets.append(
            Detection(
                accepted=reason == "",
                reason=reason,
                marker_id=f.key[:-1],
                runner_up=runner,
                mf_time=float(t[i]),
                mf_score=float(best[i]),
                mf_speed=v0,
                params=f.theta[:7],
                sd=sd,
                crb_time=float(math.sqrt(max(f.cov[0, 0], 0.0))),
                gain=f.gain,
                chi2=float(chi2),
                margin=float(margin),
                score=float(max(0.0, 1.0 - f.rss / max(f.tss, 1e-30))),
                amplitude=f.amplitude,
                window=np.array([t[sel][0], t[sel][-1]]),
            )
        )
    # one fix per transit: drop accepted detections whose imprints overlap a better one's
    acc = [d for d in dets if d.accepted]
    keep: list[Detection] = []
    for det in sorted(acc, key=lambda x: x.chi2):
        gap = 0.3 / max(abs(det.params[1]), 0.1)
        if all(abs(det.params[0] - k.params[0]) > gap for k in keep):
            keep.append(det)
    keep.sort(key=lambda x: x.params[0])
    fixes = _fixes(keep, markers, cfg)
    say("done", 1.0)
    return MarkerDetection(
        fixes=fixes,
        detections=tuple(sorted(dets, key=lambda d: d.params[0])),
        noise_v=sigma,
        amplitude_floor_v=floor,
        n_candidates=len(cand),
        bank=bank,
    )


def _fixes(dets: list[Detection], markers: dict[str, MarkerSpec], cfg: MarkerConfig) -> MarkerFixes:
    if not dets:
        return _empty_fixes()
    n = len(dets)
    pos = np.zeros((n, 2))
    axis = np.zeros(n)
    for k, d in enumerate(dets):
        mk = markers[d.marker_id]
        pos[k] = (mk.easting, mk.northing)
        axis[k] = mk.axis
    p = np.array([d.params for d in dets])
    sd = np.array([d.sd for d in dets])
    speed = p[:, 1]
    sd_along = np.hypot(np.abs(speed) * sd[:, 0], cfg.sd_along_floor_m)
    # the lateral offset's sign cannot be told from the signal (the imprint is even in it):
    # the fix sits on the marker axis, coarse across it
    sd_across = np.hypot(p[:, 4], sd[:, 4])
    return MarkerFixes(
        time=p[:, 0],
        marker_id=np.array([d.marker_id for d in dets], dtype=str),
        position_n=pos,
        axis=axis,
        speed=speed,
        lateral_offset=p[:, 4],
        height=p[:, 3],
        sd_time=sd[:, 0],
        sd_along=sd_along,
        sd_across=sd_across,
        sd_speed=sd[:, 1],
        score=np.array([d.score for d in dets]),
    )
