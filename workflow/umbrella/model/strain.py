"""Pre-strain tensor field and the spring rest lengths it prescribes.

The paper's field (Results, eq. strain_tensor_field) in cylindrical
coordinates about the symmetry axis::

    lambda(x) = l_rr(r) e_r (x) e_r + l_tt(r) e_t (x) e_t + l_zz(r) e_z (x) e_z

with each component either a constant or the power law
``l(r) = (lR - l0) (r / R)^p + l0`` (R the widest radius).  The paper varies
``l_rr`` and keeps ``l_tt = l_zz = 1``.  A spring (j, k) gets the average of
the endpoint tensors and the rest ("target") length ``|lambda_jk dx|``
(Methods, "Strain fields").

On the axis (r = 0) e_r is undefined; there the in-plane part is taken as
the isotropic average ``(l_rr + l_tt)/2`` -- exact whenever l_rr(0) = l_tt(0)
and never NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PowerLaw:
    """``l(r) = (lR - l0) (r/R)^p + l0``; a constant when ``l0 == lR``."""

    lambda0: float
    lambdaR: float
    p: float = 1.0

    def __post_init__(self):
        for name in ("lambda0", "lambdaR"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if not np.isfinite(self.p) or self.p < 0:
            raise ValueError(f"p must be >= 0, got {self.p!r}")

    def __call__(self, r, R):
        rho = np.clip(np.asarray(r, dtype=float) / R, 0.0, None)
        # 0**0 = 1 in numpy, so p = 0 gives the constant lR everywhere.
        return (self.lambdaR - self.lambda0) * rho ** self.p + self.lambda0


def component(spec) -> PowerLaw:
    """A strain component from config: a number (constant) or {lambda0, lambdaR, p}."""
    if isinstance(spec, PowerLaw):
        return spec
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return PowerLaw(float(spec), float(spec), 0.0)
    if isinstance(spec, dict):
        unknown = set(spec) - {"lambda0", "lambdaR", "p"}
        if unknown:
            raise ValueError(f"strain component: unknown keys {sorted(unknown)}; "
                             "accepted: lambda0, lambdaR, p")
        return PowerLaw(float(spec["lambda0"]), float(spec["lambdaR"]), float(spec.get("p", 1.0)))
    raise ValueError(f"strain component must be a number or a mapping, got {spec!r}")


@dataclass(frozen=True)
class StrainField:
    """The three diagonal components of the pre-strain tensor field."""

    rr: PowerLaw
    tt: PowerLaw = PowerLaw(1.0, 1.0, 0.0)
    zz: PowerLaw = PowerLaw(1.0, 1.0, 0.0)

    @classmethod
    def radial(cls, lambda0, lambdaR, p, lambda_thetatheta=1.0, lambda_zz=1.0):
        """The paper's family: power-law l_rr, other components from config."""
        return cls(PowerLaw(lambda0, lambdaR, p), component(lambda_thetatheta), component(lambda_zz))

    @classmethod
    def isotropic(cls, lam):
        """Uniform isotropic stretch ``lam`` (the exact similarity test case)."""
        c = PowerLaw(lam, lam, 0.0)
        return cls(c, c, c)

    def apply(self, xyz, v, R):
        """``lambda(x) v`` for points ``xyz`` (n,3) and vectors ``v`` (n,3)."""
        xyz = np.asarray(xyz, dtype=float)
        v = np.asarray(v, dtype=float)
        r = np.hypot(xyz[:, 0], xyz[:, 1])
        lrr, ltt, lzz = self.rr(r, R), self.tt(r, R), self.zz(r, R)
        on_axis = r == 0
        safe = np.where(on_axis, 1.0, r)
        c = np.where(on_axis, 1.0, xyz[:, 0] / safe)
        s = np.where(on_axis, 0.0, xyz[:, 1] / safe)
        vr = c * v[:, 0] + s * v[:, 1]
        vt = -s * v[:, 0] + c * v[:, 1]
        lrr_eff = np.where(on_axis, 0.5 * (lrr + ltt), lrr)
        ltt_eff = np.where(on_axis, 0.5 * (lrr + ltt), ltt)
        ar, at = lrr_eff * vr, ltt_eff * vt
        return np.stack([c * ar - s * at, s * ar + c * at, lzz * v[:, 2]], axis=1)


def rest_lengths(xyz, i, j, field: StrainField, R: float):
    """Target lengths ``|0.5 (lambda(x_i) + lambda(x_j)) (x_i - x_j)|`` per spring."""
    xyz = np.asarray(xyz, dtype=float)
    dx = xyz[i] - xyz[j]
    avg = 0.5 * (field.apply(xyz[i], dx, R) + field.apply(xyz[j], dx, R))
    return np.linalg.norm(avg, axis=1)
