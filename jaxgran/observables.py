"""The paper's observables, computed from a run's records (pure NumPy).

``records`` is the dict that ``jaxgran.simulate`` (contact dynamics, CD) and
``jaxgran.ed.simulate`` (event-driven, ED) both return, or ``io.load_run``
reads back: ``t`` (K+1,), ``x`` (K+1, N, 2), ``v`` (K+1, N, 2), ``omega``
(K+1, N) -- states at the output times, record ``"states"``; ``t_bins``
(K+1,) the bin edges, bin k = [t_bins[k], t_bins[k+1]); ``impacts`` (K, N),
``impulse`` (K, N) kg m/s, ``wall_impulse`` (K, 4, 2) kg m/s per bin.

Conventions: heights z are the y coordinate (m); spins are about +z,
counter-clockwise positive (rad/s); walls are static, so velocities are
relative to the walls.  Record access and output-time lookup are
``jaxgran.records``'s (``MissingRecordError``, ``frame_index``, re-exported
here); cracks are ``jaxgran.cracks``'s (``Crack``, ``cracks``,
``first_crack``, re-exported here).
"""

from __future__ import annotations

import math

import numpy as np

from .cracks import Crack, cracks, first_crack
from .neighbours import close_pairs
from ._walls import WALL_NAMES
from .records import TIME_TOL, MissingRecordError, bin_widths, frame_index, need, time_index

__all__ = ["MissingRecordError", "collision_rate", "recent_collision_rate", "momentum_transfer_rate", "kinetic_profile",
           "pressure_profile", "spin_map", "velocity_change", "track", "centre_of_mass", "energies", "wall_force",
           "floor_load",
           "Crack", "cracks", "first_crack", "frame_index", "SPIN_TOL", "PAPER_D",
           "wall_slip", "stick_episodes", "spin_alternation"]

SPIN_TOL = 1e-3
"""rad/s: |omega| below this counts as no spin in ``spin_map`` (a surface speed
of 5e-7 m/s for 1 mm beads, far below any velocity in the falling pile, and
above float32 round-off of spins that never changed)."""

PAPER_D = 1e-3
"""m: the paper's sphere diameter, the default length unit of the layers."""

def _masses(scene, n) -> np.ndarray:
    m = np.asarray(scene.mass, float)
    if m.shape != (n,):
        raise ValueError(f"scene has {m.shape[0] if m.ndim else 0} particles but the records have {n}")
    return m


def _g_norm(scene) -> float:
    g = float(np.linalg.norm(np.asarray(scene.gravity, float)))
    if not g > 0:
        raise ValueError(f"scene.gravity = {scene.gravity!r}: the weight unit needs a non-zero gravity")
    return g


def collision_rate(records) -> np.ndarray:
    """N_c: collisions per particle per millisecond in each bin, (K, N), 1/ms.

    What counts depends on the engine.  ED (``jaxgran.ed.simulate``): every
    collision, pair and wall alike (a pair collision counts for both
    partners).  CD (``jaxgran.simulate``): *impacts*, contacts that close with
    an approach speed above 2 |g| dt; a lasting contact carries impulse every
    step but is never counted.  In a dilute flow the two agree; in a dense pile
    they do not measure the same thing -- ED resolves a lasting contact into
    many small collisions (the more, the stiffer the packing), CD into none --
    so compare the engines with ``momentum_transfer_rate`` instead.
    Needs record "impacts".
    """
    imp = need(records, "impacts").astype(float)
    widths = bin_widths(records)
    if imp.shape[0] != widths.shape[0]:
        raise ValueError(f"impacts has {imp.shape[0]} bins but t_bins has {widths.shape[0]}")
    return imp / (widths[:, None] * 1e3)


def recent_collision_rate(records, t, window: float = 1e-3) -> np.ndarray:
    """N_c over the ``window`` (s) before the output time ``t``, (N,), 1/ms:
    collisions in [t - window, t) per ms (as ``collision_rate``), the paper's
    "collisions during the last millisecond" (Fig. 1b).  Near the start of the
    run the window is cut to [t_bins[0], t); at t_bins[0] itself it is 0.
    t - window must be a bin edge.  Needs record "impacts"."""
    imp = need(records, "impacts").astype(float)
    tb = need(records, "t_bins").astype(float)
    if not (isinstance(window, (int, float, np.integer, np.floating)) and window > 0):
        raise ValueError(f"window must be a duration > 0 s, got {window!r}")
    k1 = time_index(tb, t, "t")
    k0 = 0 if tb[k1] - window < tb[0] + TIME_TOL * window else time_index(tb, tb[k1] - window, "t - window")
    if k1 == k0:
        return np.zeros(imp.shape[1])
    return imp[k0:k1].sum(axis=0) / ((tb[k1] - tb[k0]) * 1e3)


def momentum_transfer_rate(records, scene) -> np.ndarray:
    """Normal momentum received per unit time, in units of the particle's weight, (K, N).

    ``sum |dP_n| over bin k / (width_k m_i |g|)``, dimensionless: a sphere
    resting alone on a floor gets 1; in a resting column each particle gets the
    sum of the normal force magnitudes on it over its own weight.

    This is the quantity to compare between CD and ED: the count of collisions
    is a property of the engine (ED splits a lasting contact into a burst of
    collisions whose number depends on the restitution and the TC model, CD
    carries it as one contact without impacts), but the normal momentum that
    passes through a particle per unit time is the mean normal force on it, a
    physical quantity that both engines must reproduce (it transmits the
    weight of the pile and the wall friction).  It is also what the paper's
    pressure pp (eq. 4) sums.  Needs record "impulse".
    """
    imp = need(records, "impulse").astype(float)
    widths = bin_widths(records)
    if imp.shape[0] != widths.shape[0]:
        raise ValueError(f"impulse has {imp.shape[0]} bins but t_bins has {widths.shape[0]}")
    m = _masses(scene, imp.shape[1])
    return imp / (widths[:, None] * m[None, :] * _g_norm(scene))


def _layers(z, dz, z0, z1, what="dz"):
    """Edges (L+1,) from z0 (default min z) covering [z0, z1) (default: up to max z)."""
    if not (isinstance(dz, (int, float, np.integer, np.floating)) and math.isfinite(dz) and dz > 0):
        raise ValueError(f"{what} must be a layer thickness > 0 m, got {dz!r}")
    z = z[np.isfinite(z)]
    if z.size == 0 and (z0 is None or z1 is None):
        raise ValueError("no finite particle heights to place the layers")
    z0 = float(np.min(z)) if z0 is None else float(z0)
    if z1 is None:
        n_layers = int(np.floor((float(np.max(z)) - z0) / dz)) + 1 if z.size else 1
    else:
        if not z1 > z0:
            raise ValueError(f"z1 = {z1!r} m must lie above z0 = {z0!r} m")
        n_layers = int(np.ceil((float(z1) - z0) / dz - 1e-9))
    return z0 + dz * np.arange(max(n_layers, 1) + 1)


def _layer_of(z, edges):
    """Layer index of each height, -1 outside the edges."""
    dz = edges[1] - edges[0]
    k = np.floor((z - edges[0]) / dz)
    ok = np.isfinite(k) & (k >= 0) & (k < len(edges) - 1)
    return np.where(ok, k, -1).astype(np.int64)


def kinetic_profile(records, t, dz: float = 2e-3, z0: float | None = None, z1: float | None = None):
    """The paper's K(z) (Fig. 5) at the output time ``t``: ``(z_edges, K, count)``.

    K in layer [z, z + dz) is the mean of |v|^2 (m^2/s^2) over the particles
    whose centre lies in it, mass disregarded, velocities relative to the
    walls (not to the centre of mass), as in the paper.  Layers start at
    ``z0`` (m; default: the lowest centre at t) and reach up to the highest
    centre (or cover [z0, z1) if ``z1`` is given).  Returns z_edges (L+1,) m,
    K (L,) m^2/s^2 -- NaN in an empty layer -- and count (L,) int, the
    particles per layer.  Needs record "states".
    """
    k = frame_index(records, t)
    x = need(records, "x")[k].astype(float)
    v = need(records, "v")[k].astype(float)
    edges = _layers(x[:, 1], dz, z0, z1)
    lay = _layer_of(x[:, 1], edges)
    ok = lay >= 0
    n_layers = len(edges) - 1
    count = np.bincount(lay[ok], minlength=n_layers)
    s = np.bincount(lay[ok], weights=np.sum(v[ok] ** 2, axis=1), minlength=n_layers)
    with np.errstate(invalid="ignore", divide="ignore"):
        kin = np.where(count > 0, s / np.maximum(count, 1), np.nan)
    return edges, kin, count


def pressure_profile(records, t, window: float = 5e-3, dz: float | None = None, z0: float | None = None,
                     d: float | None = None, *, scene=None, z1: float | None = None):
    """The paper's particle pressure pp(z, t) (eq. 4, Fig. 6): ``(z_edges, pp)``.

    pp in layer [z, z + dz) is the sum of |dP_n| (kg m/s) received by the
    particles of that layer over the bins of [t, t + window); each bin's
    impulse is assigned to the layer of the particle's centre at that bin's
    start, so states are needed at every bin edge (they are, when "states"
    and "impulse" are recorded together).  ``window`` (s, the paper's 5 ms)
    must be a whole number of bins from the bin edge ``t``.

    dz defaults to sqrt(3) d, two rows of the paper's lattice, with d the
    diameter: ``d`` if given, else 2 max(radius) of ``scene`` if given, else
    the paper's 1e-3 m.  Layers start at ``z0`` (default: the lowest centre
    over the window) and reach up to the highest (or cover [z0, z1)).
    Returns z_edges (L+1,) m and pp (L,) kg m/s (0 in an empty layer).
    Needs records "states" and "impulse".
    """
    tb = need(records, "t_bins").astype(float)
    imp = need(records, "impulse").astype(float)
    x = need(records, "x")
    if x.shape[0] != tb.shape[0]:
        raise ValueError(f"states at {x.shape[0]} times but {tb.shape[0]} bin edges: pp needs the state at "
                         "every bin start")
    if not (isinstance(window, (int, float, np.integer, np.floating)) and window > 0):
        raise ValueError(f"window must be a duration > 0 s, got {window!r}")
    k0 = time_index(tb, t, "t")
    k1 = time_index(tb, float(tb[k0]) + float(window), "t + window")
    if k1 <= k0:
        raise ValueError(f"window = {window!r} s covers no bin")
    if not np.isclose(tb[k1] - tb[k0], window, rtol=1e-6, atol=0):
        raise ValueError(f"window = {window!r} s is not a whole number of bins from t = {t!r} s")
    if d is None:
        d = 2 * float(np.max(np.asarray(scene.radius, float))) if scene is not None else PAPER_D
    dz = math.sqrt(3) * d if dz is None else dz
    z = x[k0:k1, :, 1].astype(float)                      # (m, N): heights at each bin start
    edges = _layers(z.ravel(), dz, z0, z1)
    lay = _layer_of(z, edges)
    ok = lay >= 0
    pp = np.bincount(lay[ok], weights=imp[k0:k1][ok], minlength=len(edges) - 1)
    return edges, pp


def _spin_sign(omega, tol):
    if not tol >= 0:
        raise ValueError(f"tol must be >= 0 rad/s, got {tol!r}")
    return np.where(np.abs(omega) < tol, 0, np.sign(omega)).astype(np.int8)


def spin_map(records, t=None, tol: float = SPIN_TOL) -> np.ndarray:
    """Sense of rotation at the output time ``t`` (N,), int: +1 counter-clockwise,
    -1 clockwise, 0 where |omega| < ``tol`` rad/s (default ``SPIN_TOL``).
    ``t=None`` gives every output time, (K+1, N).  Needs record "states"."""
    w = need(records, "omega").astype(float)
    if t is None:
        return _spin_sign(w, tol)
    return _spin_sign(w[frame_index(records, t)], tol)


def velocity_change(records, scene, t, delta: float = 1e-3) -> np.ndarray:
    """Velocity change by collisions over [t, t + delta], (N, 2), m/s.

    dv = v(t + delta) - v(t) - g delta with g = ``scene.gravity``: the free
    flight part removed, so a particle that met nothing has dv = 0.  For
    gravity (0, -9.81) this is the paper's dv_x = v_x(t + dt) - v_x(t) and
    dv_z = v_z(t + dt) - v_z(t) + 9.81 dt (Fig. 7b, dt = 1 ms).  Both t and
    t + delta must be output times.  Needs record "states".
    """
    v = need(records, "v").astype(float)
    if not (isinstance(delta, (int, float, np.integer, np.floating)) and delta > 0):
        raise ValueError(f"delta must be a duration > 0 s, got {delta!r}")
    k0 = frame_index(records, t)
    tt = need(records, "t").astype(float)
    k1 = frame_index(records, tt[k0] + delta, "t + delta")
    g = np.asarray(scene.gravity, float)
    return v[k1] - v[k0] - g * (tt[k1] - tt[k0])


def _indices(particles, n):
    p = np.atleast_1d(np.asarray(particles))
    if p.ndim != 1 or not np.issubdtype(p.dtype, np.integer):
        raise TypeError(f"particles must be integer array indices, got {particles!r}")
    if p.size and (p.min() < 0 or p.max() >= n):
        raise ValueError(f"particles must be indices in 0..{n - 1}, got {particles!r}")
    return p


def track(records, scene, particles) -> dict:
    """Time series of single particles (the paper's Figs. 2 and 3).

    ``particles``: array indices (the paper's #k is index k - 1,
    ``jaxgran.scenes.paper_index``).  Returns ``t`` (K+1,) s, ``z`` (K+1, P)
    m, ``v_z`` (K+1, P) m/s, ``omega`` (K+1, P) rad/s (counter-clockwise
    positive) and ``omega_r`` (K+1, P) m/s, the paper's surface velocity:

      omega_r = -omega r.

    Why the minus: the point of a sphere that touches the right wall is
    x + (r, 0); its velocity is v + omega e_z x (r, 0) = v + (0, omega r), so
    its vertical velocity is v_z + omega r.  It is at rest on the wall (the
    paper's sticking, "V_z = omega r") when v_z = -omega r.  The paper also
    says negative omega r means counter-clockwise: both hold for -omega r in
    our convention.  (At the left wall the contact point moves at
    v_z - omega r; the paper's ``omega r`` is defined for its particle #371 at
    the right wall.)  Needs record "states".
    """
    x = need(records, "x").astype(float)
    v = need(records, "v").astype(float)
    w = need(records, "omega").astype(float)
    p = _indices(particles, x.shape[1])
    r = np.asarray(scene.radius, float)
    if r.shape != (x.shape[1],):
        raise ValueError(f"scene has {r.shape[0] if r.ndim else 0} particles but the records have {x.shape[1]}")
    return {"t": need(records, "t").astype(float), "z": x[:, p, 1], "v_z": v[:, p, 1], "omega": w[:, p],
            "omega_r": -w[:, p] * r[p]}


def wall_slip(records, scene, particle: int, wall: str = "right", touch: float = 0.05) -> dict:
    """Slip of one particle's surface on a side wall (the paper's stick-slip, Fig. 2).

    ``particle``: array index.  Returns ``t`` (K+1,) s, ``slip`` (K+1,) m/s,
    the vertical velocity of the particle's point nearest to the wall
    (right wall: v_z + omega r; left wall: v_z - omega r, omega counter-clockwise
    positive; see ``track``), and ``touching`` (K+1,) bool: the surface is
    within ``touch`` diameters of the wall.  Needs record "states".
    """
    if wall not in ("left", "right"):
        raise ValueError(f"wall must be 'left' or 'right', got {wall!r}")
    pos = getattr(scene.walls, wall)
    if pos is None:
        raise ValueError(f"the scene has no {wall} wall")
    if not touch >= 0:
        raise ValueError(f"touch must be >= 0 diameters, got {touch!r}")
    tr = track(records, scene, [particle])
    x = need(records, "x").astype(float)[:, particle, 0]
    r = float(np.asarray(scene.radius, float)[particle])
    side = 1.0 if wall == "right" else -1.0
    gap = side * (float(pos) - x) - r
    return {"t": tr["t"], "slip": tr["v_z"][:, 0] + side * tr["omega"][:, 0] * r,
            "touching": gap < touch * 2 * r}


def stick_episodes(records, scene, particle: int, wall: str = "right", rel: float = 0.1, abs_tol: float = 0.01,
                   touch: float = 0.05, min_frames: int = 2) -> list:
    """Episodes in which a particle sticks to a side wall: a list of ``(t_start, t_end)`` in s.

    Sticking (the paper's "V_z = omega r", the contact point at rest on the
    wall) at an output time: the particle touches the wall (``wall_slip``) and
    |slip| <= ``rel`` |v_z| + ``abs_tol`` (m/s).  An episode is a run of at
    least ``min_frames`` consecutive such output times; it spans from the first
    to the last of them.  Needs record "states".
    """
    if not (rel >= 0 and abs_tol >= 0):
        raise ValueError(f"rel and abs_tol must be >= 0, got {rel!r}, {abs_tol!r}")
    if isinstance(min_frames, bool) or not isinstance(min_frames, (int, np.integer)) or min_frames < 1:
        raise ValueError(f"min_frames must be an int >= 1, got {min_frames!r}")
    ws = wall_slip(records, scene, particle, wall, touch)
    vz = need(records, "v").astype(float)[:, particle, 1]
    stick = ws["touching"] & (np.abs(ws["slip"]) <= rel * np.abs(vz) + abs_tol)
    t, out, k = ws["t"], [], 0
    while k < len(stick):
        if stick[k]:
            j = k
            while j + 1 < len(stick) and stick[j + 1]:
                j += 1
            if j - k + 1 >= min_frames:
                out.append((float(t[k]), float(t[j])))
            k = j + 1
        else:
            k += 1
    return out


def spin_alternation(records, scene, t, *, gap: float = 0.05, min_rate: float | None = None,
                     window: float = 1e-3, tol: float = SPIN_TOL):
    """How often touching neighbours spin in opposite senses at output time ``t``.

    Over the pairs whose surface gap is below ``gap`` diameters and which both
    spin (|omega| >= ``tol``), returns ``(fraction, n_pairs)``: the fraction
    with opposite spins.  Spins uncorrelated between neighbours give 0.5;
    frictional coupling (meshing gears) pushes it towards 1, the paper's
    alternating spins along lines of strong pressure.  With ``min_rate``
    (collisions per ms), only pairs of which both particles had at least that
    many collisions per ms over the last ``window`` count (needs record
    "impacts" too); ``fraction`` is NaN when no pair qualifies.  Needs record
    "states".
    """
    k = frame_index(records, t)
    x = need(records, "x").astype(float)[k]
    r = np.asarray(scene.radius, float)
    if r.shape != (x.shape[0],):
        raise ValueError(f"scene has {r.shape[0] if r.ndim else 0} particles but the records have {x.shape[0]}")
    if not gap >= 0:
        raise ValueError(f"gap must be >= 0 diameters, got {gap!r}")
    spin = spin_map(records, t, tol)
    i, j = close_pairs(x, r, gap * 2 * float(r.max()))
    keep = (spin[i] != 0) & (spin[j] != 0)
    if min_rate is not None:
        rate = recent_collision_rate(records, t, window)
        keep &= (rate[i] >= min_rate) & (rate[j] >= min_rate)
    i, j = i[keep], j[keep]
    if i.size == 0:
        return math.nan, 0
    return float(np.mean(spin[i] != spin[j])), int(i.size)


def centre_of_mass(records, scene) -> dict:
    """Mass-weighted centre of mass: ``t`` (K+1,) s, ``x`` and ``z`` (K+1,) m,
    ``v_x`` and ``v_z`` (K+1,) m/s (horizontal = x, vertical = y).  Needs record "states"."""
    x = need(records, "x").astype(float)
    v = need(records, "v").astype(float)
    m = _masses(scene, x.shape[1])
    w = m / m.sum()
    return {"t": need(records, "t").astype(float), "x": x[..., 0] @ w, "z": x[..., 1] @ w,
            "v_x": v[..., 0] @ w, "v_z": v[..., 1] @ w}


def energies(records, scene) -> dict:
    """Energies per output time, (K+1,) each, J: ``kinetic`` (translation),
    ``rotational`` (q m r^2 omega^2 / 2), ``potential`` U = -sum_i m_i g . x_i
    (zero at the origin, so gravity's work is included) and ``total``; with ``t``
    (K+1,) s.  Needs record "states"."""
    x = need(records, "x").astype(float)
    v = need(records, "v").astype(float)
    w = need(records, "omega").astype(float)
    m = _masses(scene, x.shape[1])
    r = np.asarray(scene.radius, float)
    g = np.asarray(scene.gravity, float)
    k_tr = 0.5 * np.sum(m * np.sum(v ** 2, axis=-1), axis=-1)
    k_rot = 0.5 * np.sum(scene.q * m * r ** 2 * w ** 2, axis=-1)
    u = -np.sum(m * (x @ g), axis=-1)
    return {"t": need(records, "t").astype(float), "kinetic": k_tr, "rotational": k_rot, "potential": u,
            "total": k_tr + k_rot + u}


def wall_force(records) -> np.ndarray:
    """Mean force of the particles on each wall per bin, (K, 4, 2), N:
    ``wall_impulse / bin width``, walls ordered left, right, bottom, top (0 for
    an absent wall).  The left wall is pushed towards -x, so its x force is
    <= 0.  Needs record "wall_impulse"."""
    wi = need(records, "wall_impulse").astype(float)
    widths = bin_widths(records)
    if wi.shape[0] != widths.shape[0]:
        raise ValueError(f"wall_impulse has {wi.shape[0]} bins but t_bins has {widths.shape[0]}")
    return wi / widths[:, None, None]


def floor_load(records, scene) -> np.ndarray:
    """The force of the particles on the floor per bin over their total weight, (K,),
    dimensionless: 1 when the floor carries the whole pile, less when side-wall
    friction carries part of it (Janssen).  Needs record "wall_impulse"."""
    down = -wall_force(records)[:, WALL_NAMES.index("bottom"), 1]
    return down / (float(np.sum(np.asarray(scene.mass, float))) * _g_norm(scene))
