"""Real data: imucal's Ferraris example sessions, calibrated as far as a scalar field allows.

Data (``../shared/data/imucal-example``, see its SOURCE.txt): imucal's ``annotated_session.csv``
(raw counts, 204.8 Hz, sections x_p/x_a/y_p/y_a/z_p/z_a and three full turns x_rot/y_rot/z_rot)
with imucal 2.x's FerrarisCalibration result on it
(``expected_example_cal_annotated_session.json``), and the continuous
``example_ferraris_session.csv`` (SI units, 102.4 Hz) with its section list.

imucal's model (``FerrarisCalibrationInfo``; Ferraris et al. 1995), with its defaults
``grav = 9.81`` and ``expected_angle = -360``::

    a = R_a^-1 K_a^-1 (a_raw - b_a)                        [m/s^2]
    w = R_g^-1 K_g^-1 (w_raw - K_ga a - b_g)               [deg/s]

K_a [counts per m/s^2], K_g [counts per deg/s] diagonal; R_a, R_g have unit *rows* (each sensor
axis' direction in the housing frame); b_a, b_g [counts]; K_ga [gyro counts per m/s^2].
Ferraris uses the known orientations (each axis up and down, turns about each axis):
``b_a = diag((U_p + U_n) / 2)``, ``K_a R_a = (U_p - U_n) / (2 g)``, ``K_a`` the row norms.

The thesis' scalar field (section 5.2.1) uses only ``|T SF (a_raw - b)| = g``. Six poses cannot
identify its nine parameters, so these tests fit the reduced six-parameter model (bias + scale,
T = I), which on six poses is exactly determined (zero residual, no degree of freedom), and
compare it with imucal. Every tolerance below is the figure measured on this data with a small
margin; the docstrings give the measured values and why they are what they are. The write-up
is ``docs/calibration-imucal.md``.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.optimize import least_squares

from sweepmap.calibration.scalar import ScalarFieldCalibrator
from sweepmap.calibration.static import detect_static_intervals

FloatArray = NDArray[np.float64]

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal-example"
ANNOTATED = DATA / "annotated_session.csv"
SNAPSHOT = DATA / "expected_example_cal_annotated_session.json"
SESSION = DATA / "example_ferraris_session.csv"
SECTIONS = DATA / "example_ferraris_session_list.json"

G = 9.81  # imucal's FerrarisCalibration(grav=9.81), used by the snapshot
FS_ANNOTATED = 204.8  # Hz, imucal's test_example_calibration
FS_SESSION = 102.4  # Hz, imucal's examples/basic_ferraris.py
TURN_DEG = 360.0
POSES = ("x_p", "x_a", "y_p", "y_a", "z_p", "z_a")
UP, DOWN, TURNS = ("x_p", "y_p", "z_p"), ("x_a", "y_a", "z_a"), ("x_rot", "y_rot", "z_rot")


def _require(*paths: Path) -> None:
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"imucal example data not available: {', '.join(missing)}")


# --- data -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def annotated() -> dict[str, tuple[FloatArray, FloatArray]]:
    """annotated_session.csv: part -> (acc (n, 3), gyro (n, 3)) in raw counts, file order."""
    _require(ANNOTATED)
    rows: dict[str, list[list[float]]] = {}
    with ANNOTATED.open(newline="") as fh:
        reader = csv.DictReader(fh)
        cols = ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z")
        for row in reader:
            rows.setdefault(row["part"], []).append([float(row[c]) for c in cols])
    out = {}
    for part, values in rows.items():
        v = np.asarray(values)
        out[part] = (v[:, :3], v[:, 3:])
    return out


@pytest.fixture(scope="module")
def snapshot() -> dict[str, FloatArray]:
    _require(SNAPSHOT)
    raw = json.loads(SNAPSHOT.read_text())
    assert raw["cal_type"] == "Ferraris" and raw["acc_unit"] == "m/s^2"
    assert raw["gyr_unit"] == "deg/s"
    keys = ("K_a", "R_a", "b_a", "K_g", "R_g", "K_ga", "b_g")
    return {k: np.asarray(raw[k], dtype=float) for k in keys}


@pytest.fixture(scope="module")
def session() -> tuple[FloatArray, FloatArray, FloatArray, dict[str, tuple[int, int]]]:
    """example_ferraris_session.csv: time [s], acc [m/s^2], gyro [deg/s], sections."""
    _require(SESSION, SECTIONS)
    values = np.loadtxt(SESSION, delimiter=",", skiprows=1)
    assert values.shape == (10376, 7)
    listed = json.loads(SECTIONS.read_text())
    sections = {k: (int(v["start"]), int(v["end"])) for k, v in listed.items()}
    return values[:, 0] / FS_SESSION, values[:, 4:7], values[:, 1:4], sections


# --- the estimators ---------------------------------------------------------------------------


def ferraris_acc(means: dict[str, FloatArray], g: float = G) -> tuple[FloatArray, ...]:
    """Ferraris closed form on the six pose means: b_a (3,), K_a diagonal (3,), R_a (3, 3)."""
    u_p = np.column_stack([means[p] for p in UP])  # one pose per column
    u_n = np.column_stack([means[p] for p in DOWN])
    bias = np.diag((u_p + u_n) / 2.0).copy()
    u_d = u_p - u_n  # = 2 g K_a R_a
    k = np.linalg.norm(u_d, axis=1) / (2.0 * g)  # R_a's rows are unit vectors
    r = u_d / (2.0 * g * k[:, None])
    return bias, k, r


def reduced_scalar_fit(
    means: FloatArray, g: float = G, t: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Scalar-field fit of bias b and scale SF, ``|T diag(SF) (y - b)| = g``, T held fixed
    (identity: the reduced model). ScalarFieldCalibrator fits all nine parameters and needs
    N >= 10, so the reduced fit is done here with the same solver (MINPACK LM).

    Returns bias (3,), SF (3,) [calibrated per raw], residuals (N,) and the Jacobian (N, 6).
    """
    tm = np.eye(3) if t is None else t
    y = np.asarray(means, dtype=float)
    centre = 0.5 * (y.max(axis=0) + y.min(axis=0))
    half = 0.5 * (y.max(axis=0) - y.min(axis=0))

    def fun(theta: FloatArray) -> FloatArray:
        return np.asarray(np.linalg.norm(((y - theta[:3]) * theta[3:]) @ tm.T, axis=1) - g)

    res = least_squares(
        fun, np.concatenate([centre, g / half]), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    assert res.success
    return res.x[:3], res.x[3:], np.asarray(res.fun), np.asarray(res.jac)


def reduced_fit_sd(
    means: FloatArray, sem: FloatArray, bias: FloatArray, sf: FloatArray, jac: FloatArray
) -> FloatArray:
    """(6,) standard uncertainty of (bias, SF) of the exactly determined reduced fit,
    propagated from the standard errors ``sem`` (N, 3) of the pose means (white noise; the
    lag-1 autocorrelation of these records is below 0.09): ``r_i = |SF (y_i - b)| - g`` has
    ``sd(r_i)^2 = sum_k (SF_k u_ik sem_ik)^2`` and ``theta = J^-1 r``."""
    u = (means - bias) * sf
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    var = np.sum((sf * u * sem) ** 2, axis=1)
    j_inv = np.linalg.inv(jac)
    return np.asarray(np.sqrt(np.diag(j_inv @ np.diag(var) @ j_inv.T)))


def ql(m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``m = Q L``: Q a rotation, L lower triangular with a positive diagonal (L^T L = m^T m).
    L is the thesis' ``T SF``, Q the rotation a magnitude cannot see."""
    p = np.eye(3)[::-1]
    c = np.linalg.cholesky(p @ (m.T @ m) @ p)
    lower = p @ c.T @ p
    return m @ np.linalg.inv(lower), lower


def pose_means(annotated: dict[str, tuple[FloatArray, FloatArray]]) -> dict[str, FloatArray]:
    return {p: annotated[p][0].mean(axis=0) for p in POSES}


def pose_sems(annotated: dict[str, tuple[FloatArray, FloatArray]]) -> FloatArray:
    return np.array(
        [annotated[p][0].std(axis=0, ddof=1) / math.sqrt(len(annotated[p][0])) for p in POSES]
    )


# --- 1. our reading of the data and of imucal's model ---------------------------------------


def test_ferraris_closed_form_reproduces_imucal_snapshot(annotated, snapshot):
    """Ferraris' closed form, computed here from the section means, reproduces imucal's
    snapshot: b_a, K_a, R_a, b_g, K_ga, K_g, R_g. Measured: identical to the last bit except
    K_a[2, 2] (2.8e-14 counts per m/s^2, 1.3e-16 relative) and R entries (<= 1.1e-16): the
    same arithmetic on the same integer counts, differing only in summation order. The
    tolerance 1e-12 is that rounding with a wide margin, i.e. "exact": it validates the
    reading of the file (section labels, column order, 204.8 Hz, g = 9.81, whole sections
    averaged) and of imucal's model, including the sign convention below.

    Gyroscope, as imucal: b_g is the mean of *all* samples of the six poses (sample-weighted);
    K_ga = (U_g,p - U_g,a) / (2 g); the turn sections are corrected by b_g and K_ga a (a from
    imucal's accelerometer calibration), summed / fs, divided by expected_angle = -360 deg;
    K_g are the row norms, R_g the normalised rows.
    """
    means = pose_means(annotated)
    bias, k, r = ferraris_acc(means)
    np.testing.assert_allclose(bias, snapshot["b_a"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.diag(snapshot["K_a"]), k, rtol=1e-12, atol=0)
    assert np.count_nonzero(snapshot["K_a"] - np.diag(np.diag(snapshot["K_a"]))) == 0
    np.testing.assert_allclose(r, snapshot["R_a"], rtol=0, atol=1e-12)

    gyro = {p: annotated[p][1] for p in (*POSES, *TURNS)}
    b_g = np.vstack([gyro[p] for p in POSES]).mean(axis=0)
    np.testing.assert_allclose(b_g, snapshot["b_g"], rtol=1e-12, atol=0)
    u_gp = np.column_stack([gyro[p].mean(axis=0) for p in UP])
    u_ga = np.column_stack([gyro[p].mean(axis=0) for p in DOWN])
    k_ga = (u_gp - u_ga) / (2.0 * G)
    np.testing.assert_allclose(k_ga, snapshot["K_ga"], rtol=0, atol=1e-14)

    m_acc = np.linalg.inv(r) @ np.diag(1.0 / k)
    w = np.zeros((3, 3))
    for j, p in enumerate(TURNS):
        a_cal = (annotated[p][0] - bias) @ m_acc.T
        w[:, j] = np.sum(gyro[p] - a_cal @ k_ga.T - b_g, axis=0) / FS_ANNOTATED
    m = w / -TURN_DEG  # imucal's default expected_angle
    k_g = np.linalg.norm(m, axis=1)
    np.testing.assert_allclose(np.diag(snapshot["K_g"]), k_g, rtol=1e-12, atol=0)
    np.testing.assert_allclose(m / k_g[:, None], snapshot["R_g"], rtol=0, atol=1e-12)


def test_imucal_gyro_sign_is_inverted_for_this_session(annotated, snapshot):
    """The three turns of annotated_session.csv are positive (counter-clockwise seen from the
    axis' tip): the integrated de-biased rates are +5823 .. +6004 counts s. imucal's default
    ``expected_angle = -360`` then puts the sign into R_g, whose diagonal is -0.9999, -0.9993,
    -0.9992: applying the snapshot flips the sign of every calibrated rate of this session
    (imucal's docs say to set +360 for counter-clockwise turns; its regression snapshot keeps
    the default). K_g is positive either way, so the scale comparison is unaffected."""
    for j, p in enumerate(TURNS):
        assert np.sum(annotated[p][1][:, j] - snapshot["b_g"][j]) / FS_ANNOTATED > 5800.0
    assert np.all(np.diag(snapshot["R_g"]) < -0.999)
    assert np.linalg.det(snapshot["R_g"]) < 0  # not a rotation: a reflection


# --- 2. the reduced scalar field against imucal ----------------------------------------------


def test_reduced_scalar_fit_is_exactly_determined(annotated):
    """Six equations ``|SF (y_i - b)| = g`` for six unknowns: the fit meets them exactly
    (measured residuals <= 1.8e-15 m/s^2, rounding) and the 6 x 6 Jacobian is regular (its
    column-normalised condition number measured 1.02: an up and a down pose per axis make the
    bias and scale columns nearly orthogonal). A zero residual says nothing about the fit's
    quality: there is no redundancy to check the model against; only the pose means' noise
    gives an uncertainty."""
    means = pose_means(annotated)
    y = np.vstack([means[p] for p in POSES])
    _, sf, resid, jac = reduced_scalar_fit(y)
    assert np.max(np.abs(resid)) < 1e-12
    assert np.linalg.matrix_rank(jac) == 6
    cond = np.linalg.cond(jac / np.linalg.norm(jac, axis=0))
    assert cond < 1.1
    assert np.all(sf > 0)


def test_reduced_scalar_fit_vs_imucal_accelerometer(annotated, snapshot):
    """Reduced scalar field (bias + scale, T = I) against imucal's b_a and K_a.

    Measured (counts, counts per m/s^2; imucal -> scalar field):
    b_a   -6.0189 / -48.2879 / -28.9664  ->  -6.0645 / -48.2473 / -29.5047
          difference -0.046 / +0.041 / -0.538 counts (-0.3 / +0.3 / -3.0 sd)
    K_a   208.5457 / 208.0011 / 214.7846  ->  208.5817 / 207.9541 / 214.8134 (= 1 / SF)
          relative difference +1.73e-4 / -2.26e-4 / +1.34e-4 (+2.4 / -3.1 / +1.6 sd)
    sd from the pose means' noise (0.19-0.26 counts each): bias 0.15-0.18 counts, scale
    7-8e-5 relative. Hence the tolerances: scale within 3e-4, bias within 0.6 counts.

    Why they differ: the reduced model has no misalignment. For pose j imucal's model gives
    ``y - b = g K_a R_a e_j``; the diagonal model then needs
    ``sum_i (K_i / K_sf,i)^2 R_ij^2 = 1``, i.e. the scalar-field scale takes up the *column*
    norms of R_a (1 + 1.72e-4, 1 - 2.28e-4, 1 + 5.6e-5) where Ferraris normalises the rows:
    ``K_sf,j ~ K_j |R_a[:, j]|`` to first order, a second-order effect of the 0.4-1.4 deg
    off-diagonal angles of R_a. That prediction is asserted to 1e-4 (measured 0.6e-6,
    1.4e-6, 7.8e-5). What remains, and the z bias, come from the poses not being exactly
    antipodal: Ferraris takes ``b = diag((U_p + U_n) / 2)`` and ignores the other entries of
    ``(U_p + U_n) / 2``, which should all equal b; they differ from it by up to 24.8 counts
    (the y reading of the z_p / z_a pair: the two poses are about 1.4 deg from opposite), while
    the scalar field weighs the transverse readings of each pose in its magnitude. Consistently,
    imucal's own calibration does not give |a| = g on its six poses: residuals up to
    1.46e-3 m/s^2 (about 1 sd of a pose's magnitude).
    """
    means = pose_means(annotated)
    y = np.vstack([means[p] for p in POSES])
    bias, sf, _, jac = reduced_scalar_fit(y)
    sd = reduced_fit_sd(y, pose_sems(annotated), bias, sf, jac)
    k_imucal = np.diag(snapshot["K_a"])
    rel = (1.0 / sf) / k_imucal - 1.0
    assert np.max(np.abs(rel)) < 3e-4
    assert np.max(np.abs(bias - snapshot["b_a"])) < 0.6
    assert np.max(np.abs(bias - snapshot["b_a"]) / sd[:3]) < 3.5
    assert np.max(np.abs(rel) / (sd[3:] / sf)) < 3.5

    # the explanation: column norms of R_a (second order in its misalignment angles)
    predicted = np.linalg.norm(snapshot["R_a"], axis=0) - 1.0
    np.testing.assert_allclose(rel, predicted, rtol=0, atol=1e-4)
    # non-antipodal poses: Ferraris' bias matrix is not b on every row
    u_s = np.column_stack([means[p] + means[q] for p, q in zip(UP, DOWN, strict=True)]) / 2.0
    off = u_s - snapshot["b_a"][:, None]
    assert 20.0 < np.max(np.abs(off)) < 30.0
    a = (y - snapshot["b_a"]) @ (np.linalg.inv(snapshot["R_a"]) @ np.linalg.inv(snapshot["K_a"])).T
    resid = np.linalg.norm(a, axis=1) - G
    assert 1e-3 < np.max(np.abs(resid)) < 2e-3


def test_misalignment_held_at_imucal_value_closes_the_gap(annotated, snapshot):
    """The scalar field sees only ``L = T SF``, not the rotation: writing imucal's
    ``R_a^-1 K_a^-1 = Q L`` (Q a rotation, L lower triangular) gives imucal's result in the
    thesis' parametrisation. Measured: 1 / SF = 208.5457 / 208.0010 / 214.7562 counts per
    m/s^2 (the z value 1.3e-4 below K_a[2, 2]: Ferraris' scale is along the sensor axis, the
    thesis' SF along the orthogonalised one); non-orthogonality alpha_yx, alpha_zx, alpha_zy =
    +0.062, -0.581, -0.728 deg; Q a rotation by 1.550 deg (housing to orthogonalised sensor
    frame, pose errors included), which no magnitude-based method can estimate.

    Holding T at those alphas, the exactly determined scalar-field fit of b and SF agrees with
    imucal's values to (measured) -0.033 / +0.094 / -0.151 counts (0.2 / 0.6 / 0.9 sd) and
    -0.8e-6 / -1.8e-6 / -7.8e-5 relative (<= 0.93 sd): the reduced fit's 3-sd differences are
    the misalignment it leaves out; what remains is at the noise level (the non-antipodal
    poses). Tolerances: 0.2 counts, 1e-4 relative.
    """
    m = np.linalg.inv(snapshot["R_a"]) @ np.linalg.inv(snapshot["K_a"])
    q, lower = ql(m)
    np.testing.assert_allclose(q @ q.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(q) > 0
    np.testing.assert_allclose(q @ lower, m, rtol=0, atol=1e-15)
    sf_eq = np.diag(lower)
    t_eq = lower / sf_eq[None, :]
    alpha = np.degrees([t_eq[1, 0], t_eq[2, 0], t_eq[2, 1]])
    np.testing.assert_allclose(alpha, [0.0625, -0.5808, -0.7280], atol=5e-4)
    angle = math.degrees(math.acos((np.trace(q) - 1.0) / 2.0))
    assert angle == pytest.approx(1.550, abs=1e-3)
    np.testing.assert_allclose(1.0 / sf_eq, [208.5457, 208.0010, 214.7562], atol=1e-4)

    means = pose_means(annotated)
    y = np.vstack([means[p] for p in POSES])
    bias, sf, resid, jac = reduced_scalar_fit(y, t=t_eq)
    assert np.max(np.abs(resid)) < 1e-12
    sd = reduced_fit_sd(y, pose_sems(annotated), bias, sf, jac)
    assert np.max(np.abs(bias - snapshot["b_a"])) < 0.2
    assert np.max(np.abs(sf / sf_eq - 1.0)) < 1e-4
    assert np.max(np.abs(bias - snapshot["b_a"]) / sd[:3]) < 1.0


# --- 3. gyroscope -----------------------------------------------------------------------------


def test_gyro_scale_from_turn_magnitudes_vs_imucal(annotated, snapshot):
    """Gyroscope: bias from the static poses, scale from the three 360 deg turns.

    Bias: the mean rate over all samples of the six poses (imucal's estimator) is b_g exactly:
    +1.9607 / -4.4728 / -3.6512 counts (0.118 / -0.276 / -0.225 deg/s).

    Scale, the scalar-field idea applied to the turns: each turn's integrated, de-biased rate
    vector W_j has magnitude 360 deg whatever the direction of the turn axis, so
    ``|diag(1 / K) W_j| = 360 deg`` for the three turns fixes the three scales (exactly
    determined). Measured 16.67833 / 16.18747 / 16.25348 counts per deg/s against imucal's
    16.67770 / 16.18790 / 16.25336: +3.8e-5 / -2.6e-5 / +0.7e-5 relative (tolerance 6e-5).
    The rest is imucal's K_ga a correction (<= 5.1e-5 of each integral) and its row
    normalisation (second order in R_g's non-orthogonality).

    The naive per-axis ratio ``W_jj / 360 deg`` is low by 0.6e-4 / 6.9e-4 / 8.0e-4: the
    turns were not about the sensor axes but about the vertical, 0.79 / 2.10 / 2.30 deg from
    them (from W_j's own direction), and ``1 - cos`` of those angles (0.94e-4, 6.7e-4,
    8.0e-4) accounts for that to 3.5e-5. R_g's off-diagonal entries (up to 0.038) are mostly
    that tilt of the turn axes, i.e. of the hand-held poses, not gyro misalignment: the turn
    axis is within 0.85 / 0.25 / 0.08 deg of the raw gravity direction of the same section.

    Not estimated here: R_g (gyro misalignment and gyro-to-housing rotation; the turns give
    only 3 magnitudes) and K_ga (g-sensitivity). imucal's K_ga entries are at most 2.3 sd of
    the pose means' noise from zero, and the Earth rate (15 deg/h = 0.07 counts, which
    imucal ignores) flips sign between up and down poses by the same order: this session does
    not resolve a g-sensitivity.
    """
    gyro = {p: annotated[p][1] for p in (*POSES, *TURNS)}
    b_g = np.vstack([gyro[p] for p in POSES]).mean(axis=0)
    np.testing.assert_allclose(b_g, snapshot["b_g"], rtol=1e-12)
    w = np.column_stack([np.sum(gyro[p] - b_g, axis=0) / FS_ANNOTATED for p in TURNS])
    inv_k2 = np.linalg.solve((w**2).T, np.full(3, TURN_DEG**2))
    k_turn = 1.0 / np.sqrt(inv_k2)
    k_imucal = np.diag(snapshot["K_g"])
    rel = k_turn / k_imucal - 1.0
    assert np.max(np.abs(rel)) < 6e-5
    np.testing.assert_allclose(np.linalg.norm(w / k_turn[:, None], axis=0), TURN_DEG, rtol=1e-12)

    naive = np.diag(w) / TURN_DEG
    rel_naive = naive / k_imucal - 1.0
    assert np.all(rel_naive < 0) and np.max(np.abs(rel_naive)) < 1e-3
    cos_tilt = np.diag(w) / np.linalg.norm(w, axis=0)
    tilt = np.degrees(np.arccos(cos_tilt))
    np.testing.assert_allclose(tilt, [0.787, 2.096, 2.296], atol=0.005)
    np.testing.assert_allclose(rel_naive, cos_tilt - 1.0, rtol=0, atol=4e-5)
    for j, p in enumerate(TURNS):
        g_dir = annotated[p][0].mean(axis=0) - snapshot["b_a"]
        cos = abs(g_dir @ w[:, j]) / (np.linalg.norm(g_dir) * np.linalg.norm(w[:, j]))
        assert math.degrees(math.acos(min(cos, 1.0))) < 0.9

    # imucal's K_ga, in units of its noise (the pose means' standard errors)
    sem = {p: gyro[p].std(axis=0, ddof=1) / math.sqrt(len(gyro[p])) for p in POSES}
    sem_diff = np.column_stack([np.hypot(sem[p], sem[q]) for p, q in zip(UP, DOWN, strict=True)])
    z = snapshot["K_ga"] * 2.0 * G / sem_diff
    assert np.max(np.abs(z)) < 2.5


# --- 4. the continuous session: sweepmap's static detection, and why nine parameters fail ----


def test_continuous_session_static_detection_and_scalar_fits(session):
    """example_ferraris_session.csv (SI units, so nominal scale 1 and bias 0; no imucal
    snapshot for it, but the first test validates the closed form against imucal).

    sweepmap's detector (1 s window, accelerometer and gyroscope quiet, >= 2 s) finds 13
    static intervals: the six poses, plus the x_p / y_p / z_p poses again before and after
    each turn (a turn about the vertical leaves gravity where it was). Each hand-annotated
    pose section lies inside one detected interval's core, and the means agree to (measured)
    <= 6.3e-4 m/s^2 (tolerance 1e-3). So there are 13 intervals but only six gravity
    directions.

    Given all 13, the nine-parameter ScalarFieldCalibrator is not refused (N >= 10, not
    planar, condition number 5.8e5 < its limit 1e8) but warns, and its result is meaningless
    (alpha_yx = -2.4 rad, SF_x = 0.37 instead of ~1; the alphas' sds 10-89 rad): the SOURCE
    note in numbers.

    The reduced fit on the six detected poses against the Ferraris closed form on the same
    six means: 1 / SF = 0.996741 / 1.002498 / 1.023321 vs K = 0.996749 / 1.002424 / 1.023374
    (relative -0.8e-5 / +7.4e-5 / -5.3e-5, tolerance 1e-4), biases 0.53663 / -0.61649 /
    0.39857 vs 0.53707 / -0.61643 / 0.39888 m/s^2 (<= 4.5e-4 m/s^2, tolerance 1e-3): the same
    second-order misalignment effect as on the annotated session. This sensor's nominal
    2048 counts per g is off by -0.3 / +0.2 / +2.3 % and its offsets are 41-63 mg.
    """
    t, acc, gyro, sections = session
    si = detect_static_intervals(t, acc, window_s=1.0, min_duration_s=2.0, gyro=gyro)
    assert len(si) == 13
    pose_index = []
    for p in POSES:
        s, e = sections[p]
        inside = (si.core_start_index <= s) & (si.core_end_index >= e)
        assert np.count_nonzero(inside) == 1, p
        pose_index.append(int(np.flatnonzero(inside)[0]))
        np.testing.assert_allclose(si.mean[pose_index[-1]], acc[s:e].mean(axis=0), atol=1e-3)
    directions = si.mean / np.linalg.norm(si.mean, axis=1, keepdims=True)
    distinct = [directions[0]]
    for d in directions[1:]:
        if all(d @ e < math.cos(math.radians(10.0)) for e in distinct):
            distinct.append(d)
    assert len(distinct) == 6

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the non-convergence warnings, besides the one below
        with pytest.warns(RuntimeWarning, match="poorly conditioned"):
            full = ScalarFieldCalibrator(reference_magnitude=G).fit(si.mean)
    assert full.condition_number_ > 1e5
    assert np.max(full.params_sd_[:3]) > 1.0  # misalignment sd in rad: undetermined

    detected = si.mean[pose_index]
    bias, sf, resid, _ = reduced_scalar_fit(detected)
    assert np.max(np.abs(resid)) < 1e-12
    b_f, k_f, _ = ferraris_acc(dict(zip(POSES, detected, strict=True)))
    assert np.max(np.abs((1.0 / sf) / k_f - 1.0)) < 1e-4
    assert np.max(np.abs(bias - b_f)) < 1e-3
    np.testing.assert_allclose(1.0 / sf, [0.996741, 1.002498, 1.023321], atol=2e-6)
    np.testing.assert_allclose(k_f, [0.996749, 1.002424, 1.023374], atol=2e-6)
