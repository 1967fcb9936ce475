"""The physics of a marker imprint: discs, the marker frame and the forward model.

A complex magnetic marker (thesis section 5.1.3) is a row of flat discs (Fe = chrome steel,
Al = aluminium, 9.4 mm) lying on the ground. Its detector signal is the sum over the discs of
the double-D head's response (:func:`sweepmap.physics.head.response`) to each disc's moment
tensor, evaluated at the disc centre in body axes -- the same physics the simulator uses.

Marker frame
------------
Origin at the marker centre on the level of the disc tops; ``u`` along the marker axis (the
direction of the code, tail first), ``w`` 90 degrees to its left, up. The coil centre is at
``(s, l, h)``: ``s`` along-track distance from the marker centre, ``l`` the lateral offset
(positive to the left of the axis, as in ``truth/marker_passes``), ``h`` the height of the coil
plane above the disc tops. The nominal head attitude over a marker has body x along ``w`` (the
operator stands beside the marker row and sweeps along it; thesis section 5.1.1), so a pass
runs along body y and the discs pass under one D, the sensitive strip and then the other D.
The attitude is ``R_mb = Rz(pi/2 + yaw) Ry(pitch) Rx(roll)`` (conventions: z-y-x Euler angles);
``roll`` tilts the head in the direction of the sweep (the thesis' tilt of +-20 deg).

Symmetries of the double-D head (identical D's, reciprocity ``h_R.M.h_T = h_T.M.h_R``): its
response to a flat, vertically symmetric disc is even in body x and in body y, so an imprint
with ``pitch = yaw = 0`` is even in the lateral offset ``l`` (its sign cannot be told from the
signal) and a single disc's imprint is even in ``s``; a pass in the opposite direction is the
time reverse of the imprint, i.e. the imprint of the reversed code.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sweepmap.conventions import MU0
from sweepmap.physics import head as headmod
from sweepmap.physics import objects
from sweepmap.types import DISC_THICKNESS_M, MarkerSpec

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Disc materials of the code letters (thesis section 5.1.3; the simulator's
#: ``sweepmap.sim.targets.DISC_MATERIALS`` uses the same).
DISC_MATERIALS: Final = {"Fe": "chrome-steel", "Al": "aluminium"}


def parse_code(code: str) -> tuple[str, ...]:
    """Disc materials of a code such as ``"FeAlFeAl"`` -> ``("Fe", "Al", "Fe", "Al")``.

    Raises
    ------
    ValueError
        When the code is empty or not made of ``Fe`` / ``Al``.
    """
    out, rest = [], code
    while rest:
        if rest[:2] not in DISC_MATERIALS:
            raise ValueError(f"marker code {code!r} is not made of Fe/Al")
        out.append(rest[:2])
        rest = rest[2:]
    if not out:
        raise ValueError("marker code is empty")
    return tuple(out)


def disc_offsets(n_discs: int, pitch_m: float) -> FloatArray:
    """(K,) along-axis offsets [m] of the disc centres from the marker centre, tail first."""
    return np.asarray((np.arange(n_discs) - (n_discs - 1) / 2.0) * float(pitch_m), dtype=float)


def disc_tensor(material: str, diameter_m: float, frequency_hz: float) -> ComplexArray:
    """(3, 3) complex moment tensor [m^3] of a flat disc of code letter ``material`` in axes
    whose z is the disc's normal (:func:`sweepmap.physics.objects.disc`)."""
    body = objects.disc(diameter_m, DISC_THICKNESS_M, DISC_MATERIALS[material])
    return np.asarray(body.moment_tensor(frequency_hz), dtype=complex)


def attitude_mb(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> FloatArray:
    """(N, 3, 3) rotation body -> marker frame, ``Rz(pi/2 + yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    roll, pitch, yaw : (N,) float, rad
        Deviations from the nominal attitude (body x along the marker's left ``w``).
    """
    r, p, y = np.broadcast_arrays(
        np.atleast_1d(np.asarray(roll, float)),
        np.atleast_1d(np.asarray(pitch, float)),
        np.atleast_1d(np.asarray(yaw, float)) + math.pi / 2,
    )
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.empty((*r.shape, 3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def imprint_from_poses(
    head: headmod.DoubleDHead,
    materials: Sequence[str],
    offsets_m: ArrayLike,
    position_m: ArrayLike,
    r_mb: ArrayLike,
    disc_diameter_m: float = 0.0094,
) -> ComplexArray:
    """Noise-free detector output [V] of a marker for head poses in the marker frame.

    Parameters
    ----------
    head : DoubleDHead
    materials : sequence of "Fe" / "Al", length K
    offsets_m : (K,) float, m -- along-axis disc offsets (:func:`disc_offsets`).
    position_m : (N, 3) float, m -- coil centre ``(s, l, h)`` in the marker frame.
    r_mb : (N, 3, 3) float -- attitude, body -> marker frame.
    disc_diameter_m : float, m

    Returns
    -------
    (N,) complex, V
    """
    pos = np.atleast_2d(np.asarray(position_m, float))
    r = np.asarray(r_mb, float).reshape(-1, 3, 3)
    r = np.broadcast_to(r, (pos.shape[0], 3, 3))
    f = head.config.frequency_hz
    out = np.zeros(pos.shape[0], dtype=complex)
    tensors = {m: disc_tensor(m, disc_diameter_m, f) for m in set(materials)}
    for mat, off in zip(materials, np.asarray(offsets_m, float), strict=True):
        d_m = np.array([off, 0.0, -DISC_THICKNESS_M / 2.0]) - pos
        points_b = np.einsum("nji,nj->ni", r, d_m)
        m_b = np.einsum("nji,jk,nkl->nil", r, tensors[mat], r)
        out += headmod.response(head, points_b, m_b)
    return out


def imprint(
    head: headmod.DoubleDHead,
    marker: MarkerSpec,
    s: ArrayLike,
    height: ArrayLike,
    lateral: ArrayLike = 0.0,
    roll: ArrayLike = 0.0,
    pitch: ArrayLike = 0.0,
    yaw: ArrayLike = 0.0,
) -> ComplexArray:
    """Imprint of ``marker`` [V] at coil positions ``(s, lateral, height)`` [m] of the marker
    frame and attitude deviations ``roll, pitch, yaw`` [rad] (all broadcast to (N,))."""
    s_, h_, l_, r_, p_, y_ = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(a, float)) for a in (s, height, lateral, roll, pitch, yaw))
    )
    pos = np.stack([s_.ravel(), l_.ravel(), h_.ravel()], axis=1)
    rot = attitude_mb(r_.ravel(), p_.ravel(), y_.ravel())
    discs = marker.discs
    return imprint_from_poses(
        head, discs, disc_offsets(len(discs), marker.pitch_m), pos, rot, marker.disc_diameter_m
    ).reshape(s_.shape)


def response_scale(head: headmod.DoubleDHead) -> complex:
    """Detector output [V] per unit coupling ``h_R . M . h_T`` [m^3 A^2/m^2 per A^2]."""
    cfg = head.config
    return complex(cfg.gain * np.exp(1j * cfg.phase) * head.omega * MU0 * cfg.tx_current_a)
