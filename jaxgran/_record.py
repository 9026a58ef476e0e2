"""What a run records, per step and per recording interval.

Only requested observables are computed: each is behind a Python ``if`` on the
static ``record`` tuple, so an unrequested one is not in the compiled program.

Record ``"contacts"`` inside JAX is a fixed-capacity table per interval, keyed by
contact identity and not by neighbour-list slot, so a rebuild of the list inside
an interval neither moves nor drops what a pair has collected:

  partner (N, M) int32   row i: the partners j > i that carried an impulse in the
                         interval, N for an empty entry (the active mask is
                         ``partner < N``); M = the cache's ``max_neighbors``
  impulse (N, M, 2)      sum over the interval's steps of the impulse on i,
                         P_n n + P_t t, kg m/s
  normal  (N, M, 2)      sum of P_n n (its direction is the P_n-weighted mean normal)
  wall_pn, wall_pt (W, N) the summed normal and tangential impulses of the W
                         present walls (their normals are fixed)
  overflow () int32      ``OVERFLOW_NEIGHBORS`` when a row ran out of entries:
                         the driver regrows max_neighbors and redoes the chunk

``contact_rows`` compacts it on the host into the records' flat arrays.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._contacts import OVERFLOW_NEIGHBORS
from ._run import CD_RECORDABLE as RECORDABLE   # the names the CD engine records
from ._run import CONTACT_KEYS
from ._solver import slot_impulse
from ._walls import WALL_NAMES, WALL_NORMALS

__all__ = ["RECORDABLE", "empty_bins", "accumulate", "step_observables", "record_overflow", "contact_rows",
           "join_contact_rows"]


def empty_bins(record, scene, dtype, cache=None):
    """Zeroed bins of the requested records; ``cache`` (the ``ContactCache``) sizes
    the ``"contacts"`` table."""
    n = scene.radius.shape[0]
    bins = {}
    if "impacts" in record:
        bins["impacts"] = jnp.zeros((n,), jnp.int32)
    if "impulse" in record:
        bins["impulse"] = jnp.zeros((n,), dtype)
    if "wall_impulse" in record:
        bins["wall_impulse"] = jnp.zeros((len(WALL_NAMES), 2), dtype)
    if "contacts" in record:
        m, w = cache.max_neighbors, len(scene.walls.present())
        bins["contacts"] = {"partner": jnp.full((n, m), n, jnp.int32), "impulse": jnp.zeros((n, m, 2), dtype),
                            "normal": jnp.zeros((n, m, 2), dtype), "wall_pn": jnp.zeros((w, n), dtype),
                            "wall_pt": jnp.zeros((w, n), dtype), "overflow": jnp.zeros((), jnp.int32)}
    return bins


def accumulate(bins, obs):
    return {k: _merge(bins[k], obs[k]) if k == "contacts" else bins[k] + obs[k] for k in bins}


def record_overflow(bins):
    """Overflow bits of the interval's bins (0 unless the contacts table overflowed)."""
    return bins["contacts"]["overflow"] if "contacts" in bins else jnp.zeros((), jnp.int32)


def _merge(acc, step):
    """Add one step's pair slots (C, N) into the interval's table (N, M) by partner.

    A slot whose partner is already in row i adds to that entry; new partners take
    the row's next free entries (a row's entries fill from the left and are never
    freed within an interval).  Each row holds a partner once and each colour a
    pair once, so at most one slot meets an entry and the sums are exact whatever
    the slot layout (which changes when the neighbour list is rebuilt)."""
    part = acc["partner"]
    n, m = part.shape
    p, mask = step["partner"], step["mask"]
    n_col = p.shape[0]
    match = (part[None] == p[:, :, None]) & mask[:, :, None]                  # (C, N, M)
    found = jnp.any(match, axis=2)
    new = mask & ~found
    count = jnp.sum(part < n, axis=1, dtype=jnp.int32)                        # entries used in row i
    slot = count[None] + jnp.cumsum(new, axis=0, dtype=jnp.int32) - 1          # the next free ones, in order
    over = jnp.any(new & (slot >= m))
    dest = jnp.where(found, jnp.argmax(match, axis=2).astype(jnp.int32), slot)
    dest = jnp.where(mask & (dest < m), dest, m)                               # (C, N); m: none
    hit = dest[:, :, None] == jnp.arange(m, dtype=jnp.int32)                   # (C, N, M)
    # the one slot (colour) feeding each entry, C for none: gathers, not sums over colours
    src = jnp.where(jnp.any(hit, axis=0), jnp.argmax(hit, axis=0), n_col)     # (N, M)
    rows = jnp.arange(n, dtype=jnp.int32)[:, None]
    pad = lambda a, fill: jnp.concatenate([a, jnp.full_like(a[:1], fill)])
    partner = jnp.where(src < n_col, pad(p, n)[src, rows], part)
    add = lambda key: acc[key] + pad(step[key], 0)[src, rows]
    return {"partner": partner, "impulse": add("impulse"), "normal": add("normal"),
            "wall_pn": acc["wall_pn"] + step["wall_pn"], "wall_pt": acc["wall_pt"] + step["wall_pt"],
            "overflow": acc["overflow"] | jnp.where(over, OVERFLOW_NEIGHBORS, 0).astype(jnp.int32)}


def step_observables(record, scene, pairs, walls, pn, pt, wall_pn, wall_pt):
    """Per-step contributions to the requested bins (pairs count for both particles)."""
    obs = {}
    if "impacts" in record:
        hits = jnp.sum(pairs.impact & (pn > 0), axis=0, dtype=jnp.int32)
        if walls is not None:
            hits = hits + jnp.sum(walls.impact & (wall_pn > 0), axis=0, dtype=jnp.int32)
        obs["impacts"] = hits
    if "impulse" in record:
        tot = jnp.sum(pn, axis=0)
        if walls is not None:
            tot = tot + jnp.sum(wall_pn, axis=0)
        obs["impulse"] = tot
    if "wall_impulse" in record:
        rows = []
        present = scene.walls.present()
        # the particles push each wall with minus the impulses they receive from it
        on_walls = -jnp.sum(slot_impulse(walls, wall_pn, wall_pt), axis=1) if walls is not None else None
        for name in WALL_NAMES:
            rows.append(on_walls[present.index(name)] if name in present else jnp.zeros((2,), pn.dtype))
        obs["wall_impulse"] = jnp.stack(rows)
    if "contacts" in record:
        i = jnp.arange(pn.shape[1], dtype=jnp.int32)[None, :]
        # a pair once, from its lower index (both slots hold the same impulse, opposite)
        obs["contacts"] = {"partner": pairs.partner, "mask": (pairs.partner > i) & ((pn > 0) | (pt != 0)),
                           "impulse": slot_impulse(pairs, pn, pt), "normal": pn[..., None] * pairs.n,
                           "wall_pn": wall_pn, "wall_pt": wall_pt}
    return obs


def contact_rows(table, first_frame: int, walls_present, dtype=None) -> dict:
    """The records' flat ``CONTACT_KEYS`` arrays (host, NumPy) of K intervals'
    tables (the dict above, each array with a leading K axis); interval k is
    frame ``first_frame + k + 1``.  Rows sorted by frame, i, j (walls first, as
    in the ED engine); ``contact_n`` is the P_n-weighted mean normal,
    normalised, and ``contact_pn``/``contact_pt`` the summed impulse's
    components along it and its tangent, so P = pn n + pt t exactly."""
    part = np.asarray(table["partner"])
    n_int, n = part.shape[:2]
    dtype = np.asarray(table["impulse"]).dtype if dtype is None else dtype
    k, i, s = np.nonzero(part < n)
    p = np.asarray(table["impulse"], np.float64)[k, i, s]
    ns = np.asarray(table["normal"], np.float64)[k, i, s]
    norm = np.linalg.norm(ns, axis=1, keepdims=True)
    nh = np.divide(ns, norm, out=np.zeros_like(ns), where=norm > 0)
    th = np.stack([-nh[:, 1], nh[:, 0]], axis=1)
    wall_pn, wall_pt = np.asarray(table["wall_pn"], np.float64), np.asarray(table["wall_pt"], np.float64)
    kw, w, iw = np.nonzero((wall_pn > 0) | (wall_pt != 0))
    codes = np.array([-1 - WALL_NAMES.index(name) for name in walls_present], np.int64)
    normals = np.array([WALL_NORMALS[name] for name in walls_present], np.float64).reshape(-1, 2)
    frame = np.concatenate([k, kw]) + first_frame + 1
    ii = np.concatenate([i, iw])
    jj = np.concatenate([part[k, i, s].astype(np.int64), codes[w]])
    order = np.lexsort((jj, ii, frame))
    rows = {"contact_frame": frame, "contact_i": ii, "contact_j": jj,
            "contact_n": np.concatenate([nh, normals[w]]),
            "contact_pn": np.concatenate([np.sum(p * nh, axis=1), wall_pn[kw, w, iw]]),
            "contact_pt": np.concatenate([np.sum(p * th, axis=1), wall_pt[kw, w, iw]])}
    kinds = {"contact_frame": np.int32, "contact_i": np.int32, "contact_j": np.int32}
    return {key: rows[key][order].astype(kinds.get(key, dtype)) for key in CONTACT_KEYS}


def join_contact_rows(parts, dtype) -> dict:
    """``contact_rows`` of consecutive chunks concatenated (frames already global)."""
    kinds = {"contact_frame": np.int32, "contact_i": np.int32, "contact_j": np.int32}
    shapes = {"contact_n": (0, 2)}
    return {key: (np.concatenate([c[key] for c in parts]) if parts
                  else np.zeros(shapes.get(key, (0,)), kinds.get(key, dtype))) for key in CONTACT_KEYS}
