"""Numerical robustness of the navigation filter (issue 10): the Joseph-form scalar update and
symmetric positive-definite covariances through whole runs, the smoother's included.

The filter keeps full covariances only in the smoother's replayed chunk buffers (module
docstring of :mod:`sweepmap.navigation.filter`); :func:`_all_covariances` drives the same
compiled kernels as :func:`sweepmap.navigation.run._smooth` does, one chunk and one backward
step at a time, and collects every P+, P- and smoothed covariance of a run.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sweepmap.navigation import NavigationConfig
from sweepmap.navigation import filter as kf
from sweepmap.navigation.aiding.ranging import MAX_SENSORS
from sweepmap.navigation.run import _forward, _smooth, prepare
from sweepmap.types import ImuData, Session

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "navigation_bench.py"
_spec = importlib.util.spec_from_file_location("navigation_bench", _BENCH)
assert _spec is not None and _spec.loader is not None
nb = importlib.util.module_from_spec(_spec)
sys.modules["navigation_bench"] = nb
_spec.loader.exec_module(nb)

NX = kf.NX
EPS = float(np.finfo(float).eps)


# -- the scalar update ---------------------------------------------------------------------


def _ill_conditioned(rng: np.random.Generator, lo: float = 1e-12, hi: float = 1e2) -> np.ndarray:
    """A symmetric positive-definite 16 x 16 matrix with eigenvalues log-spaced lo .. hi in a
    random basis (condition number 1e14 by default)."""
    q, _ = np.linalg.qr(rng.standard_normal((NX, NX)))
    p = (q * np.logspace(np.log10(lo), np.log10(hi), NX)) @ q.T
    return 0.5 * (p + p.T)


def _sparse_row(rng: np.random.Generator) -> np.ndarray:
    """A Jacobian row touching 1-3 states, as the aiding rows do."""
    h = np.zeros(NX)
    idx = rng.choice(NX, size=int(rng.integers(1, 4)), replace=False)
    h[idx] = rng.standard_normal(len(idx))
    return h


def _short_form(p: np.ndarray, dx: np.ndarray, ph: np.ndarray, innov: float, s: float) -> None:
    """The former update, as the reference: ``P_ij -= (ph_i / s) ph_j`` over all i, j
    (``np.outer`` rounds exactly as that loop did: one product, one subtraction)."""
    dx += ph * (innov / s)
    p -= np.outer(ph / s, ph)


def _exact_update(p: np.ndarray, h: np.ndarray, r: float) -> np.ndarray:
    """``P - P h h^T P / (h^T P h + r)`` in extended precision from the same float inputs."""
    pl, hl = p.astype(np.longdouble), h.astype(np.longdouble)
    phl = pl @ hl
    return np.asarray(pl - np.outer(phl, phl) / (hl @ phl + np.longdouble(r)))


def _tolerance(p: np.ndarray) -> float:
    """Round-off scale of one 16-state update: a few n eps ||P||_2."""
    return 8.0 * NX * EPS * float(np.linalg.norm(p, 2))


def _fuse_sequence(p0: np.ndarray, rng: np.random.Generator, n: int, rel_r: float) -> list[Any]:
    """Fuse ``n`` near-perfect scalar measurements (r = rel_r h^T P h) one after another with
    the filter's kernels; per step: (P before, h, r, P after, dx before, dx after, k innov)."""
    p = p0.copy()
    dx = np.zeros(NX)
    ph = np.empty(NX)
    out = []
    for _ in range(n):
        h = _sparse_row(rng)
        r = rel_r * float(h @ p @ h)
        innov, s = kf._innovation_variance(p, h, dx, float(rng.normal()), r, ph)
        before, dx_before = p.copy(), dx.copy()
        kf._fuse(p, dx, h, ph, innov, s, r)
        out.append((before, h, r, p.copy(), dx_before, dx.copy(), ph * (innov / s)))
    return out


def test_joseph_update_is_the_kalman_update_within_round_off() -> None:
    """GIVEN ill-conditioned covariances (eigenvalues 1e-12 .. 1e2) and sequences of
    near-perfect measurements (r = 1e-14 h^T P h), WHEN fused with ``_fuse``, THEN every P+
    equals the extended-precision Kalman update within a few n eps ||P|| (the Joseph
    expansion is the right update, not merely a symmetric one), and dx moves by k innov."""
    rng = np.random.default_rng(10)
    for _ in range(40):
        for before, h, r, after, dx0, dx1, step in _fuse_sequence(
            _ill_conditioned(rng), rng, 8, 1e-14
        ):
            err = np.linalg.norm((after - _exact_update(before, h, r)).astype(float), 2)
            assert err <= _tolerance(before)
            assert np.array_equal(dx1, dx0 + step)


def test_joseph_update_is_exactly_symmetric_and_psd_the_short_form_is_not() -> None:
    """GIVEN the same ill-conditioned sequences, WHEN fused with ``_fuse``, THEN each P+ is
    exactly symmetric (bit for bit) and its smallest eigenvalue is no lower than the exact
    update's of the same P, less a few n eps ||P||, and >= -(a few n eps ||P0||);
    the former short form, fed the identical inputs, leaves P+ asymmetric in its last bits
    (the case found: almost every update)."""
    rng = np.random.default_rng(11)
    n_updates = n_asym_short = 0
    for _ in range(40):
        p0 = _ill_conditioned(rng)
        for before, h, r, after, dx0, _, _ in _fuse_sequence(p0, rng, 8, 1e-14):
            assert np.array_equal(after, after.T)
            lam = float(np.linalg.eigvalsh(after)[0])
            # P before may already hold the round-off of the earlier, larger steps (a few
            # n eps ||P0||: -1.8e-15 seen with ||P0|| = 100), which the exact update keeps;
            # the step itself adds none beyond its own round-off
            exact = float(np.linalg.eigvalsh(_exact_update(before, h, r).astype(float))[0])
            assert lam >= min(0.0, exact) - _tolerance(before)
            assert lam >= -_tolerance(p0)
            ref, dref = before.copy(), dx0.copy()
            ph = np.empty(NX)
            innov, s = kf._innovation_variance(ref, h, dref, 0.5, r, ph)
            _short_form(ref, dref, ph, innov, s)
            n_asym_short += int(not np.array_equal(ref, ref.T))
            n_updates += 1
    assert n_asym_short > 0.9 * n_updates


def test_joseph_update_stays_psd_under_a_gain_error_the_short_form_does_not() -> None:
    """GIVEN a near-perfect measurement (r = 1e-14 h^T P h) and a gain 1e-10 too large (s
    passed 1e-10 low; any gain error larger than r / s does it), WHEN fused, THEN the Joseph
    form stays positive semi-definite within round-off and deviates from the optimal update
    by round-off only (the gain error enters to second order), while the short form turns
    indefinite: h^T P+ h < 0, a negative variance of the measured combination (Bucy & Joseph
    1968)."""
    rng = np.random.default_rng(12)
    for _ in range(20):
        p0 = _ill_conditioned(rng)
        h = rng.standard_normal(NX)
        r = 1e-14 * float(h @ p0 @ h)
        ph = np.empty(NX)
        innov, s = kf._innovation_variance(p0, h, np.zeros(NX), 0.0, r, ph)
        s_low = s * (1.0 - 1e-10)
        tol = _tolerance(p0)
        joseph, short = p0.copy(), p0.copy()
        kf._fuse(joseph, np.zeros(NX), h, ph, innov, s_low, r)
        _short_form(short, np.zeros(NX), ph, innov, s_low)
        assert float(np.linalg.eigvalsh(joseph)[0]) >= -tol
        exact = _exact_update(p0, h, r).astype(float)
        assert np.linalg.norm(joseph - exact, 2) <= tol
        # the short form's error is first order: 1e-10 ph ph^T / s, far above round-off
        assert float(np.linalg.eigvalsh(0.5 * (short + short.T))[0]) < -10 * tol
        assert float(h @ short @ h) < 0.0 < float(h @ joseph @ h) + tol


# -- whole runs ---------------------------------------------------------------------------


@dataclasses.dataclass
class _Covariances:
    post: np.ndarray  # (N, 16, 16) P+ of every epoch (replayed)
    prior: np.ndarray  # (N, 16, 16) P- (index 0 unused)
    smoothed: np.ndarray  # (N, 16, 16)
    replay_matches_checkpoints: bool  # chunk-end P+ of the replay == first pass's, bit for bit
    replay_matches_diagonals: bool  # every replayed diag(P+) == the first pass's float32 diag
    smoothed_diag_reference: np.ndarray  # (N, 16) the smoother's own variances (run._smooth)
    time: np.ndarray


def _all_covariances(session: Session, calibration: Any) -> _Covariances:
    """Every covariance of a navigated run: the first pass (``run._forward``), then each chunk
    replayed with ``kf.run_filter(replay=True)`` into the chunk buffers and swept back one
    epoch at a time with ``kf.smooth_chunk``, exactly as ``kf.run_smoother`` does."""
    fixes = nb.fixes_from_truth(session, np.random.default_rng(7))
    cfg = NavigationConfig()
    prep = prepare(session, fixes, calibration, cfg)
    chunk = max(16, int(cfg.smoother_chunk))
    fw = _forward(prep, chunk)
    n = len(prep.time)
    rows = prep.rows
    post = np.full((n, NX, NX), np.nan)
    prior = np.full((n, NX, NX), np.nan)
    smoothed = np.full((n, NX, NX), np.nan)
    buf_post = np.empty((chunk + 1, NX, NX))
    buf_prior = np.empty((chunk + 1, NX, NX))
    buf_phi = np.empty((chunk + 1, NX, NX))
    nom = fw.nom.copy()
    sdiag = np.empty_like(fw.pdiag)
    scoil = np.empty_like(fw.coil)
    e = np.zeros(NX)
    ps = np.zeros((NX, NX))
    ckpt_ok = diag_ok = True
    for c in range((n - 2) // chunk, -1, -1):
        k0 = c * chunk
        k_end = min(k0 + chunk, n - 1)
        kf.run_filter(
            prep.time, prep.gyro_b, prep.acc_b, prep.gravity_n, prep.earth_rate_n, prep.lever_b,
            prep.qc, prep.qx, prep.corr_len, fw.ckpt_x[c], fw.ckpt_p[c], k0, k_end,
            np.searchsorted(rows.epoch, k0 + 1), rows.epoch, rows.group, rows.source, rows.kind,
            rows.z, rows.r, rows.par, prep.gates, prep.timeouts, True, fw.status,
            np.zeros((1, 3)), np.zeros(len(prep.gates)), np.zeros(MAX_SENSORS + 1),
            np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros((1, NX)),
            np.zeros(1, np.int64), np.zeros((1, 17)), np.zeros((1, NX), np.float32),
            np.zeros((1, 3), np.float32), np.zeros((1, NX)), chunk, np.zeros((1, 17)),
            np.zeros((1, NX, NX)), buf_post, buf_prior, buf_phi,
        )  # fmt: skip
        m = k_end - k0
        post[k0 : k_end + 1] = buf_post[: m + 1]
        prior[k0 + 1 : k_end + 1] = buf_prior[1 : m + 1]
        diag = np.diagonal(buf_post[: m + 1], axis1=1, axis2=2).astype(np.float32)
        diag_ok &= bool(np.array_equal(diag, fw.pdiag[k0 : k_end + 1]))
        if k_end % chunk == 0:
            ckpt_ok &= bool(np.array_equal(buf_post[m], fw.ckpt_p[k_end // chunk]))
        if k_end == n - 1:
            ps[:, :] = buf_post[m]
            smoothed[n - 1] = ps
        for k in range(k_end - 1, k0 - 1, -1):
            i0 = k - k0
            kf.smooth_chunk(
                k, k + 1, buf_post[i0:], buf_prior[i0:], buf_phi[i0:], fw.dx, e, ps, nom,
                prep.lever_b, sdiag, scoil,
            )  # fmt: skip
            smoothed[k] = ps
    _, ref_sdiag, _ = _smooth(prep, fw, chunk, lambda step, fraction: None)
    return _Covariances(
        post, prior, smoothed, ckpt_ok, diag_ok, np.asarray(ref_sdiag, float), prep.time
    )


def _drop_imu(session: Session, windows: tuple[float, ...], width: float = 0.5) -> Session:
    """The session with the IMU rows of ``[t0, t0 + width)`` removed for each t0 (dropouts)."""
    imu = session.imu
    keep = np.ones(len(imu.time), bool)
    for t0 in windows:
        keep &= ~((imu.time >= t0) & (imu.time < t0 + width))

    def cut(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else a[keep]

    new = ImuData(imu.time[keep], imu.acc_i[keep], imu.gyro_i[keep], cut(imu.mag_i),
                  cut(imu.temperature))  # fmt: skip
    return dataclasses.replace(session, imu=new)


_GAPS = (12.0, 23.3, 36.1, 47.7)


@pytest.fixture(scope="module")
def numerics_runs() -> dict[str, tuple[Session, _Covariances]]:
    cal = nb.device_calibration()
    clean = nb.survey("pinpoint", 21, duration_s=60.0)
    gappy = _drop_imu(nb.survey("pinpoint", 22, duration_s=60.0), _GAPS)
    return {
        "clean": (clean, _all_covariances(clean, cal)),
        "dropouts": (gappy, _all_covariances(gappy, cal)),
    }


def _scaled_min_eigenvalues(p: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of each ``D^-1/2 P D^-1/2`` (unit diagonal: the states' units and
    their 1e10 spread of variances do not enter; 0 means singular, < 0 indefinite)."""
    d = 1.0 / np.sqrt(np.einsum("nii->ni", p))
    return np.linalg.eigvalsh(p * d[:, :, None] * d[:, None, :])[:, 0]


@pytest.mark.parametrize("case", ["clean", "dropouts"])
def test_every_covariance_of_a_run_is_symmetric_positive_definite(
    numerics_runs: dict[str, tuple[Session, _Covariances]], case: str
) -> None:
    """GIVEN a 60 s pinpoint session (and one with four 0.5 s IMU dropouts), WHEN navigated,
    THEN every P+ and P- of the filter and every smoothed covariance is exactly symmetric, has
    positive variances, factors by Cholesky, and its correlation matrix has a positive
    smallest eigenvalue."""
    _, cov = numerics_runs[case]
    n = len(cov.time)
    for name, p in (("P+", cov.post), ("P-", cov.prior[1:]), ("smoothed", cov.smoothed)):
        assert np.isfinite(p).all(), f"{case} {name}: epochs not covered"
        assert np.array_equal(p, np.swapaxes(p, 1, 2)), f"{case} {name}: not symmetric"
        assert (np.einsum("nii->ni", p) > 0).all(), f"{case} {name}: a variance <= 0"
        np.linalg.cholesky(p)  # raises LinAlgError on any matrix that is not PD
        lam = _scaled_min_eigenvalues(p)
        assert (lam > 0).all(), f"{case} {name}: min eigenvalue {lam.min():.2e}"
    assert cov.post.shape[0] == n


@pytest.mark.parametrize("case", ["clean", "dropouts"])
def test_the_inspected_covariances_are_the_runs_own(
    numerics_runs: dict[str, tuple[Session, _Covariances]], case: str
) -> None:
    """The replay reproduces the first pass bit for bit (chunk-end P+ equals the checkpoint,
    every diagonal equals the stored variances), and the step-by-step sweep gives the
    smoother's own variances: the covariances checked above are those of the run."""
    _, cov = numerics_runs[case]
    assert cov.replay_matches_checkpoints
    assert cov.replay_matches_diagonals
    diag = np.einsum("nii->ni", cov.smoothed).astype(np.float32).astype(float)
    np.testing.assert_allclose(diag, cov.smoothed_diag_reference, rtol=1e-5)


def test_dropouts_show_in_the_covariance(
    numerics_runs: dict[str, tuple[Session, _Covariances]],
) -> None:
    """Across each 0.5 s IMU dropout the prediction's position variance grows (one long
    step of process noise and velocity uncertainty), and the time step really is 0.5 s."""
    _, cov = numerics_runs["dropouts"]
    dt = np.diff(cov.time)
    for t0 in _GAPS:
        k = int(np.searchsorted(cov.time, t0 + 0.5))
        assert dt[k - 1] > 0.5
        var_before = np.trace(cov.post[k - 1][:2, :2])
        var_after = np.trace(cov.prior[k][:2, :2])
        assert var_after > var_before
