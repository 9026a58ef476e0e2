"""The paper's impulse law (eqs. 1-3) as a numba kernel on scalars.

Same conventions and the same operation order as ``jaxgran.collision``
(``jaxgran/_law.py``): ``n`` points from particle 2 to particle 1,
``t = (-n_y, n_x)``, ``v_c = v1 - v2 - (r1 w1 + r2 w2) t``, the impulse on
particle 1 is ``P_n n + P_t t`` and particle 2 receives the opposite; a wall is
``m2 = inf`` (it does not move).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["collide_kernel", "collide"]


@njit(cache=True, error_model="numpy", inline="always")
def collide_kernel(nx, ny, v1x, v1y, w1, v2x, v2y, w2, r1, r2, m1, m2, eps, mu, beta0, q):
    """One collision; returns (v1x', v1y', w1', v2x', v2y', w2', P_n, P_t).

    P_n >= 0 and P_t are the normal and tangential impulse on particle 1 (kg m/s).
    A separating pair (u_n >= 0) comes back unchanged with zero impulse.
    """
    tx = -ny
    ty = nx
    vrx = v1x - v2x
    vry = v1y - v2y
    un = vrx * nx + vry * ny
    if not un < 0.0:
        return v1x, v1y, w1, v2x, v2y, w2, 0.0, 0.0
    ut = (vrx * tx + vry * ty) - (r1 * w1 + r2 * w2)
    inv2 = 0.0 if math.isinf(m2) else 1.0 / m2
    m12 = 1.0 / (1.0 / m1 + inv2)
    if ut == 0.0:
        beta = beta0
    else:
        # Coulomb limit: |P_t| <= mu P_n  <=>  beta <= beta1
        beta1 = -1.0 + (1.0 + 1.0 / q) * mu * (1.0 + eps) * abs(un) / abs(ut)
        beta = min(beta0, beta1)
    pn = -m12 * (1.0 + eps) * un
    pt = -(q / (1.0 + q)) * m12 * (1.0 + beta) * ut
    dpx = pn * nx + pt * tx
    dpy = pn * ny + pt * ty
    return (v1x + dpx / m1, v1y + dpy / m1, w1 - pt / (q * m1 * r1),
            v2x - dpx * inv2, v2y - dpy * inv2, w2 - pt * inv2 / (q * r2), pn, pt)


def collide(n, v1, w1, v2, w2, r1, r2, m1, m2, eps, mu, beta0, q=0.4):
    """``jaxgran.collision`` for one collision, in float64 NumPy via the numba kernel.

    Same arguments and returns (v1', w1', v2', w2'); ``m2 = inf`` is a wall.
    """
    out = collide_kernel(float(n[0]), float(n[1]), float(v1[0]), float(v1[1]), float(w1),
                         float(v2[0]), float(v2[1]), float(w2), float(r1), float(r2),
                         float(m1), float(m2), float(eps), float(mu), float(beta0), float(q))
    return np.array(out[0:2]), out[2], np.array(out[3:5]), out[5]
