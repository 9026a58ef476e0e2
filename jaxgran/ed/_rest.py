"""Resting contacts with a wall: the kinematics of a disk that rolls or slides on it.

A disk resting on wall w (normal n into the domain, tangent t = (-n_y, n_x))
has zero normal velocity and acceleration: the wall's normal force cancels
gravity's normal component g_n = g.n < 0.  Along t it feels g_t = g.t and the
wall's friction F (per unit mass f), which acts at the contact point, so the
slip u_t = v.t - r omega (the contact velocity of ``jaxgran.collision``) obeys
du_t/dt = g_t + f (1 + 1/q), d(v.t)/dt = g_t + f, d omega/dt = -f / (q r):

* smooth (mu_wall = 0 or beta0_wall = -1): f = 0, it slides freely;
* rolling (u_t = 0) where static friction can hold it, q |g_t| <= (1 + q) mu |g_n|:
  f = -q g_t / (1 + q), u_t stays 0;
* else sliding: f = -mu |g_n| sign(u_t) (sign(g_t) from rest), until u_t reaches 0
  (a ROLL event, ``_predict``).

On a level floor a sliding disk launched at v0 without spin decelerates at
mu g and rolls from t = v0 / ((1 + 1/q) mu g) at v0 / (1 + q).

These run on the rare events that touch a resting particle, so they are not
inlined (each inlined copy lengthens numba's compile of the event loop).
"""

from __future__ import annotations

import math

from numba import njit

from ._predict import AW, AX, AY, FREE, NX, NY, R, VX, VY, W, X, Y


@njit(cache=True, error_model="numpy")
def fly(P, rest, i, gx, gy):
    """Particle i leaves any resting contact: it falls freely."""
    rest[i] = FREE
    P[i, AX] = gx
    P[i, AY] = gy
    P[i, AW] = 0.0


@njit(cache=True, error_model="numpy", inline="always")
def normal_speed(P, i, w):
    """v.n of particle i (its stored velocity) for wall w: > 0 away from the wall."""
    return P[i, VX] * NX[w] + P[i, VY] * NY[w]


@njit(cache=True, error_model="numpy")
def land(P, i, w, pos):
    """Put particle i onto wall w at position ``pos``: no normal velocity, touching (exactly)."""
    if w == 0:
        P[i, VX] = 0.0
        P[i, X] = pos + P[i, R]
    elif w == 1:
        P[i, VX] = 0.0
        P[i, X] = pos - P[i, R]
    elif w == 2:
        P[i, VY] = 0.0
        P[i, Y] = pos + P[i, R]
    else:
        P[i, VY] = 0.0
        P[i, Y] = pos - P[i, R]


@njit(cache=True, error_model="numpy")
def slide(P, rest, i, w, gx, gy, mu, beta0, q, roll):
    """Set the accelerations of particle i resting on wall w (stored velocity and spin) and rest[i].

    ``roll``: its slip has just reached zero (to round-off): it rolls if friction can hold it.
    """
    nx, ny = NX[w], NY[w]
    tx, ty = -ny, nx
    gn = gx * nx + gy * ny
    gt = gx * tx + gy * ty
    r = P[i, R]
    ut = P[i, VX] * tx + P[i, VY] * ty - r * P[i, W]
    code = w
    if mu == 0.0 or beta0 == -1.0:
        f = 0.0
    elif (ut == 0.0 or roll) and q * abs(gt) <= (1.0 + q) * mu * abs(gn):
        f = -q * gt / (1.0 + q)
    else:
        sgn = math.copysign(1.0, ut) if ut != 0.0 else math.copysign(1.0, gt)
        f = -mu * abs(gn) * sgn
        code = w + 4
    at = gt + f
    # the normal acceleration is zero exactly: tx, ty are 0 or +-1
    P[i, AX] = at * tx
    P[i, AY] = at * ty
    P[i, AW] = -f / (q * r)
    rest[i] = code
