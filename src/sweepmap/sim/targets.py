"""Buried objects and markers as the physics sees them: positions and moment tensors.

A target is one or more :class:`sweepmap.physics.objects.Spheroid` parts at site positions
(a low-metal anti-personnel mine is a steel firing pin and a spring). Markers are rows of flat
discs (thesis section 5.1.3: "Fe" = chrome steel, "Al" = aluminium, 9.4 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sweepmap.physics import objects
from sweepmap.sim.scenario import RandomTargets, TargetSpec
from sweepmap.types import DISC_THICKNESS_M, MarkerSpec, TruthTarget

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

DISC_MATERIALS = {"Fe": "chrome-steel", "Al": "aluminium"}

#: Composite kinds: kind -> list of (part kind, material, equivalent diameter [m], offset [m]
#: along the item's axis). The PMA-2/PMN-class low-metal mine: a steel firing pin
#: (20 x 2.5 mm) and a striker spring, about 1 g of steel in all.
COMPOSITES: dict[str, list[tuple[str, str, float, float]]] = {
    "ap-mine-low-metal": [("firing-pin", "steel", 0.0046, 0.0), ("spring", "steel", 0.005, 0.006)],
}


@dataclass(frozen=True)
class Part:
    """One metal part: site position (3,) [m], its ``Spheroid`` and rotation object->site."""

    position_n: FloatArray
    body: objects.Spheroid
    rot_no: FloatArray

    def moment_n(self, frequency_hz: float) -> ComplexArray:
        """(3, 3) complex moment tensor in site axes [m^3]."""
        return np.asarray(
            objects.tensor_in_frame(self.body.moment_tensor(frequency_hz), self.rot_no)
        )


def _axis_rotation(tilt: float, azimuth: float) -> FloatArray:
    """Rotation taking object z (its symmetry axis) to the direction tilted by ``tilt`` from
    vertical towards ``azimuth`` (CCW from +easting)."""
    ct, st, ca, sa = math.cos(tilt), math.sin(tilt), math.cos(azimuth), math.sin(azimuth)
    r_tilt = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])  # about y
    r_az = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    return r_az @ r_tilt


def target_parts(spec: TargetSpec) -> list[Part]:
    """The metal parts of a target specification."""
    rot = _axis_rotation(spec.tilt, spec.azimuth)
    centre = np.array([spec.easting, spec.northing, -spec.depth_m])
    if spec.kind in COMPOSITES:
        return [
            Part(centre + rot @ np.array([0.0, 0.0, off]), objects.make_object(kind, mat, d), rot)
            for kind, mat, d, off in COMPOSITES[spec.kind]
        ]
    return [Part(centre, objects.make_object(spec.kind, spec.material, spec.diameter_m), rot)]


def truth_target(spec: TargetSpec) -> TruthTarget:
    """The truth record of a target: its equivalent-sphere diameter over all parts."""
    parts = target_parts(spec)
    volume = sum(p.body.volume_m3 for p in parts)
    material = spec.material if spec.kind not in COMPOSITES else COMPOSITES[spec.kind][0][1]
    return TruthTarget(
        id=spec.id,
        kind=spec.kind,
        material=material,
        diameter_m=float(2.0 * (3.0 * volume / (4.0 * math.pi)) ** (1.0 / 3.0)),
        easting=spec.easting,
        northing=spec.northing,
        depth_m=spec.depth_m,
        threat=spec.threat,
    )


def marker_parts(marker: MarkerSpec) -> list[Part]:
    """The discs of a marker, lying flat (symmetry axis vertical)."""
    return [
        Part(
            pos,
            objects.disc(marker.disc_diameter_m, DISC_THICKNESS_M, DISC_MATERIALS[code]),
            np.eye(3),
        )
        for pos, code in zip(marker.disc_positions_n(), marker.discs, strict=True)
    ]


#: Clutter mix of random targets: (kind, material, equivalent-sphere diameter range [m]; the
#: kind fixes the proportions, see :func:`sweepmap.physics.objects.make_object`: foil of
#: 2-4 mm equivalent is a 20-40 mm sheet of 20 um).
CLUTTER = [
    ("foil", "aluminium", (0.002, 0.004)),
    ("fragment", "steel", (0.005, 0.02)),
    ("nail", "steel", (0.006, 0.010)),
    ("cartridge-case", "brass", (0.010, 0.016)),
    ("sphere", "chrome-steel", (0.010, 0.025)),
    ("sphere", "inox-420", (0.010, 0.025)),
    ("sphere", "aluminium", (0.010, 0.025)),
    ("sphere", "brass", (0.010, 0.025)),
    ("sphere", "bronze", (0.010, 0.025)),
]


def random_targets(
    cfg: RandomTargets, rng: np.random.Generator, start_index: int = 1
) -> list[TargetSpec]:
    """Draw ``cfg.count`` targets in the region: threats are low-metal mines, the rest clutter."""
    e0, e1, n0, n1 = cfg.region_m
    out = []
    for k in range(cfg.count):
        e, n = rng.uniform(e0, e1), rng.uniform(n0, n1)
        depth = rng.uniform(*cfg.depth_m)
        tilt, az = rng.uniform(0, math.pi / 2), rng.uniform(-math.pi, math.pi)
        ident = f"R{start_index + k}"
        if rng.uniform() < cfg.threat_fraction:
            out.append(
                TargetSpec(
                    ident,
                    "ap-mine-low-metal",
                    "steel",
                    0.0,
                    e,
                    n,
                    depth,
                    True,
                    rng.uniform(0, 0.3),
                    az,
                )
            )
        else:
            kind, material, (d0, d1) = CLUTTER[int(rng.integers(len(CLUTTER)))]
            out.append(
                TargetSpec(
                    ident, kind, material, float(rng.uniform(d0, d1)), e, n, depth, False, tilt, az
                )
            )
    return out
