"""The paper's three-parameter impulse law (Luding et al. 1996, eqs. 1-3).

Conventions (used everywhere in jaxgran):
  * ``n`` is the unit normal pointing from particle 2 to particle 1.
  * ``t = (-n_y, n_x)`` is the tangent, ``omega`` the angular velocity about +z.
  * the contact-point relative velocity is
        v_c = v1 - v2 - (r1 omega1 + r2 omega2) t,
    with normal part u_n = v_c . n (< 0: approaching) and tangential part
    u_t = v_c . t.
  * the impulse on particle 1 is P = P_n n + P_t t; particle 2 receives -P.
    It changes omega1 by -r1 P_t / I1 and omega2 by -r2 P_t / I2, I = q m r^2.
  * ``m2 = inf`` is a wall: it does not move.

For spheres the contact's Delassus operator is diagonal in (n, t):
    W_n = 1/m1 + 1/m2,   W_t = (1 + 1/q) W_n,
so the local Signorini-Coulomb problem decouples and its exact solution is the
closed form below.  ``collision`` is the paper's eqs. (1)-(3) for one isolated
collision; ``contact_impulse`` is the same law in the projection form used by the
Gauss-Seidel solver, and reproduces ``collision`` for one contact to round-off.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["collision", "contact_impulse", "inv_mass", "inv_masses", "tangent"]


def _safe_div(a, b):
    """a / b, with 0 where b == 0 (and a finite gradient there)."""
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1), 0)


def tangent(n):
    """t = (-n_y, n_x): the tangent of the sign conventions above."""
    return jnp.stack([-n[..., 1], n[..., 0]], axis=-1)


def inv_mass(m):
    """1/m, with 1/inf = 0 for walls and no NaN in value or gradient."""
    wall = jnp.isinf(m)
    return jnp.where(wall, 0, 1 / jnp.where(wall, 1, m))


def inv_masses(m1, m2, q):
    """(W_n, W_t): the normal and tangential inverse effective masses of a contact.

    W_n = 1/m1 + 1/m2 (1/inf = 0 for a wall, with no NaN in value or gradient).
    """
    inv_mn = 1 / m1 + inv_mass(m2)
    return inv_mn, (1 + 1 / q) * inv_mn


def contact_impulse(un, ut, pn, pt, target_n, target_t, inv_mn, inv_mt, mu, friction=True):
    """Exact local solve of one contact, given its accumulated impulse (pn, pt).

    ``un``, ``ut`` are the current contact velocities (they include ``pn``, ``pt``).
    ``inv_mn``, ``inv_mt``: the inverse effective masses W_n, W_t (``inv_masses``).
    Returns the new (pn, pt) such that, with the other contacts frozen,
      normal:  u_n+ >= target_n  complementary to  P_n >= 0   (Signorini/Newton)
      tangent: u_t+ = target_t if that needs |P_t| <= mu P_n  (sticking), else
               |P_t| = mu P_n opposing the slip                (Coulomb sliding).
    """
    pn_new = jnp.maximum(0, pn + (target_n - un) / inv_mn)
    if not friction:
        return pn_new, jnp.zeros_like(pt)
    bound = mu * pn_new
    pt_new = jnp.clip(pt + (target_t - ut) / inv_mt, -bound, bound)
    return pn_new, pt_new


def collision(n, v1, omega1, v2, omega2, r1, r2, m1, m2, eps, mu, beta0, q=0.4):
    """One instantaneous collision by the paper's eqs. (1)-(3).

    Args (SI units; arrays broadcast, ``vmap`` for batches):
      n:      (2,) unit normal from particle 2 to particle 1.
      v1, v2: (2,) velocities; omega1, omega2: angular velocities (rad/s, CCW +).
      r1, r2: radii; m1, m2: masses (``m2 = inf`` for a wall).
      eps, mu, beta0: normal restitution, friction coefficient, maximum
              tangential restitution.  q: inertia factor, I = q m r^2.

    Returns (v1', omega1', v2', omega2').  A separating pair (v_c . n >= 0) is returned
    unchanged.  The impulse on particle 1 is
        dP = -m12 (1 + eps) v_c^n - q/(1+q) m12 (1 + beta) v_c^t,
        beta = min(beta0, beta1),
        beta1 = -1 + (1 + 1/q) mu (1 + eps) |v_c^n| / |v_c^t|   (Coulomb limit),
    which for q = 2/5 are the paper's 2/7 and 7/2.
    """
    n = jnp.asarray(n)
    t = tangent(n)
    vrel = v1 - v2
    un = jnp.sum(vrel * n, axis=-1)
    ut = jnp.sum(vrel * t, axis=-1) - (r1 * omega1 + r2 * omega2)
    inv_mn, _ = inv_masses(m1, m2, q)
    m12 = 1 / inv_mn
    beta1 = -1 + _safe_div((1 + 1 / q) * mu * (1 + eps) * jnp.abs(un), jnp.abs(ut))
    beta = jnp.where(ut == 0, beta0, jnp.minimum(beta0, beta1))
    approaching = un < 0
    pn = jnp.where(approaching, -m12 * (1 + eps) * un, 0)
    pt = jnp.where(approaching, -(q / (1 + q)) * m12 * (1 + beta) * ut, 0)
    dp = pn[..., None] * n + pt[..., None] * t
    inv2 = inv_mass(m2)
    v1n = v1 + dp / jnp.expand_dims(m1, -1)
    v2n = v2 - dp * jnp.expand_dims(inv2, -1)
    omega1n = omega1 - pt / (q * m1 * r1)
    omega2n = omega2 - pt * inv2 / (q * r2)
    return v1n, omega1n, v2n, omega2n
