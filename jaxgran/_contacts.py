"""Neighbour search and contact colouring, inside ``jit``, with fixed capacities.

The contact cache holds, for every colour c and particle i, the index of the one
particle ``partner[c, i]`` that i meets in colour c (``N`` for none).  A colour is
a matching of the candidate-contact graph: no particle appears twice in it, so a
Gauss-Seidel pass over one colour is a dense, conflict-free vector operation over
particles -- no scatter.  Each pair appears in both of its particles' rows and is
computed identically at both ends (same inputs, same operations), so momentum
is conserved exactly.

Candidates are pairs closer than r_i + r_j + skin, found with a cell list sorted
by cell key (unbounded domains allowed: a falling pile needs no bottom).  The
list is rebuilt when the particles have moved more than skin/2 relative to each
other since the last build (``relative_drift``); impulses of pairs that persist across a rebuild are carried over
(warm start by contact identity).

Every fixed-size buffer has an overflow bit (``OVERFLOW_*``); ``simulate`` checks
them and redoes a chunk with more room.  Nothing is dropped silently.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._types import pytree_dataclass, static

__all__ = ["ContactCache", "Overflow", "allocate", "build", "needs_rebuild", "rebuild_if_needed", "relative_drift", "relative_spread", "OVERFLOW_CELL",
           "OVERFLOW_NEIGHBORS", "OVERFLOW_COLORS", "OVERFLOW_SKIN", "OVERFLOW_DOMAIN",
           "describe_overflow", "MAX_COLORS"]


class Overflow(enum.IntFlag):
    """Which contact buffer overflowed (``ContactCache.overflow``, ``info["overflow"]``).

    ``str(Overflow(bits))`` names them; inside JAX the bits are plain int32.
    """
    CELL = 1        # a cell held more than max_per_cell particles
    NEIGHBORS = 2   # a particle had more than max_neighbors candidates
    COLORS = 4      # the colouring needed more than max_colors colours or rounds
    SKIN = 8        # a particle moved more than skin/2 in one step (contacts may be missed)
    DOMAIN = 16     # the cell grid spans more cells than int32 keys can index

    def __str__(self):
        return ", ".join(_NAMES[bit] for bit in Overflow if self & bit) or "none"


_NAMES = {Overflow.CELL: "cell list (max_per_cell)", Overflow.NEIGHBORS: "neighbour list (max_neighbors)",
          Overflow.COLORS: "contact colouring (max_colors)", Overflow.SKIN: "skin (a particle outran it in one step)",
          Overflow.DOMAIN: "cell grid (particles spread over too large a domain)"}

# plain ints, for jnp.where inside traced code and for the public jaxgran.OVERFLOW_* names
OVERFLOW_CELL, OVERFLOW_NEIGHBORS, OVERFLOW_COLORS, OVERFLOW_SKIN, OVERFLOW_DOMAIN = (int(b) for b in Overflow)

MAX_COLORS = 32          # colours are bits of a uint32 mask in the colouring
COLOR_ROUNDS = 24        # colouring rounds of a first build; the paper's pile needs about 10
MAX_COLOR_ROUNDS = 1024  # past this many rounds (at MAX_COLORS colours) a colour overflow is an error
EXACT_COUNT_N = 4000     # up to this many particles the neighbour count is measured pair by pair
LATTICE_MIN_N = 1000     # Solver(colouring=None): "lattice" for hexagonal packings of at least this many
HEADROOM, SLACK = 1.5, 2  # a measured capacity c is sized to HEADROOM c + SLACK


def describe_overflow(bits: int) -> str:
    """The overflowed buffers named, e.g. ``"cell list (max_per_cell), skin (...)"``; ``"none"`` for 0."""
    return str(Overflow(int(bits)))


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class ContactCache:
    """Neighbour list, colouring and warm-start impulses (see module docstring).

    partner:  (C, N) int32, the partner of particle i in colour c, N for none.
    pn, pt:   (C, N) normal and tangential impulses of the last step, per slot.
    wall_pn, wall_pt: (W, N) the same for the W present walls.
    x_ref:    (N, 2) positions at the last build.
    overflow: int32 bit mask of the last build (``OVERFLOW_*``).
    x_lo:     (N, 2) the low-order part of the positions, x = state.x + x_lo,
              kept in single precision only (zeros in double; see ``_step``).
    colouring: "greedy" or "lattice" (static; see ``_structure``).
    """

    partner: Any
    pn: Any
    pt: Any
    wall_pn: Any
    wall_pt: Any
    x_ref: Any
    overflow: Any
    x_lo: Any
    skin: float = static()
    max_neighbors: int = static()
    max_per_cell: int = static()
    color_rounds: int = static()
    colouring: str = static(default="greedy")

    @property
    def max_colors(self) -> int:
        return int(self.partner.shape[0])


def _mix(u):
    """A bijection of uint32 (a multiply-xorshift hash): distinct ids, scrambled order."""
    u = u * jnp.uint32(0x9E3779B1)
    u = u ^ (u >> 15)
    u = u * jnp.uint32(0x85EBCA77)
    return u ^ (u >> 13)


def _candidates(x, radius, skin, max_per_cell, max_neighbors):
    """(nbr (N, K) int32 with N as padding, overflow bits) by a sorted cell list."""
    n = x.shape[0]
    h = 2 * jnp.max(radius) + skin
    cell = jnp.floor((x - jnp.min(x, axis=0)) / h)
    ncx = jnp.max(cell[:, 0]) + 1
    # keys must fit int32: flag the (rare) huge sparse domain instead of wrapping
    domain_bad = (jnp.max(cell[:, 1]) + 2) * (ncx + 2) > 2.0**31 - 1
    cx = cell[:, 0].astype(jnp.int32)
    cy = cell[:, 1].astype(jnp.int32)
    ncx = ncx.astype(jnp.int32)
    key = cy * ncx + cx
    order = jnp.argsort(key)
    skeys = key[order]
    # the 3 x 3 block of cells around each particle, searched in one batch
    dy = jnp.array([-1, -1, -1, 0, 0, 0, 1, 1, 1], jnp.int32)
    dx = jnp.array([-1, 0, 1, -1, 0, 1, -1, 0, 1], jnp.int32)
    ok = (cx[:, None] + dx >= 0) & (cx[:, None] + dx < ncx) & (cy[:, None] + dy >= 0)       # (N, 9)
    k = (cy[:, None] + dy) * ncx + (cx[:, None] + dx)
    start = jnp.searchsorted(skeys, k, side="left").astype(jnp.int32)
    end = jnp.searchsorted(skeys, k, side="right").astype(jnp.int32)
    count = jnp.where(ok, end - start, 0)
    over = jnp.any(count > max_per_cell)
    m = jnp.arange(max_per_cell, dtype=jnp.int32)
    cand = order[jnp.clip(start[:, :, None] + m, 0, n - 1)].reshape(n, -1)                   # (N, 9 K)
    mask = (m < count[:, :, None]).reshape(n, -1)
    d = x[:, None, :] - x[cand]
    d2 = jnp.sum(d * d, axis=-1)
    cut = radius[:, None] + radius[cand] + skin
    mask = mask & (d2 < cut * cut) & (cand != jnp.arange(n)[:, None])
    # compact each row's hits, in order, into its first slots: a running count and a
    # scatter (a sort along the rows cost more than the rest of the build)
    slot = jnp.cumsum(mask, axis=1, dtype=jnp.int32) - 1
    count = slot[:, -1] + 1
    slot = jnp.where(mask, slot, max_neighbors)                 # misses and extras fall off the end
    rows = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], slot.shape)
    nbr = jnp.full((n, max_neighbors), n, jnp.int32).at[rows, slot].set(cand.astype(jnp.int32), mode="drop")
    bits = (jnp.where(over, OVERFLOW_CELL, 0) | jnp.where(jnp.any(count > max_neighbors), OVERFLOW_NEIGHBORS, 0)
            | jnp.where(domain_bad, OVERFLOW_DOMAIN, 0))
    return nbr, bits


HEXATIC_MIN = 0.5
"""|psi_6| of the candidate edges above which the colouring prefers lattice colours."""


def _sextuple(dx, dy):
    """(cos 6 theta, sin 6 theta) of the direction (dx, dy) by the double- and triple-angle
    formulas (no trigonometric function: a build's largest cost before); (1, 0) for (0, 0)."""
    r2 = dx * dx + dy * dy
    ok = r2 > 0
    safe = jnp.where(ok, r2, 1)
    c2, s2 = jnp.where(ok, (dx * dx - dy * dy) / safe, 1), jnp.where(ok, 2 * dx * dy / safe, 0)
    return c2 * (c2 * c2 - 3 * s2 * s2), s2 * (3 * c2 * c2 - s2 * s2)


def _lattice_preference(x, nbr):
    """Each edge's preferred colour, as a uint32 bit (N, K): k + 3 p for lattice
    direction k and parity p; 0 (no preference) unless the candidate graph is a
    hexagonal packing.

    In a hexagonal packing the candidate edges run along three directions k (60
    degrees apart) and along each direction they form chains in which alternate edges
    share no particle, so direction and parity colour the lattice with Delta = 6
    colours (greedy colouring in a random order needs about 9).  The packing counts as
    hexagonal when the edges' bond-orientational order |psi_6| = |<exp(6 i theta)>|
    exceeds ``HEXATIC_MIN`` (1 on a lattice, about 0 on a square or random packing);
    arg(psi_6) / 6 is the lattice's orientation.  The parity is the edge midpoint's
    position along its direction, in units of the direction's mean spacing, less the
    direction's phase: the midpoints of neighbouring chains are shifted by half a
    spacing, so the phase (the circular mean of the midpoints modulo half a spacing)
    keeps every lattice midpoint a quarter spacing from a rounding boundary, wherever
    the packing sits.  Both rows of an edge compute the same bit.  Where the packing
    is not a perfect lattice this is only a hint: the rounds fall back to the lowest
    free colour and ``_kempe`` repairs what is left above Delta.  The colours run
    through the three directions before the parity changes (k + 3 p, not 2 k + p): on a
    settled pile the sweeps then converge about as fast as in the greedy order, and
    slower with the directions one after another (residual after 1000 sweeps 1.1e-4
    m/s against 8e-5).
    """
    n = nbr.shape[0]
    i = jnp.arange(n, dtype=jnp.int32)[:, None]
    valid = nbr < n
    a, b = jnp.where(valid, jnp.minimum(i, nbr), 0), jnp.where(valid, jnp.maximum(i, nbr), 0)
    x = x - jnp.min(x, axis=0)
    d = x[b] - x[a]
    mid = 0.5 * (x[a] + x[b])
    cos6, sin6 = _sextuple(d[..., 0], d[..., 1])
    count = jnp.maximum(jnp.sum(valid, dtype=x.dtype), 1)
    psi_re = jnp.sum(jnp.where(valid, cos6, 0)) / count
    psi_im = jnp.sum(jnp.where(valid, sin6, 0)) / count
    hexagonal = psi_re * psi_re + psi_im * psi_im > HEXATIC_MIN ** 2

    def bits(_):
        theta0 = jnp.arctan2(psi_im, psi_re) / 6
        angles = theta0 + jnp.arange(3, dtype=x.dtype) * (jnp.pi / 3)
        axes = jnp.stack([jnp.cos(angles), jnp.sin(angles)])                         # (2, 3)
        proj = jnp.abs(d @ axes)                                                      # (N, K, 3)
        k = jnp.argmax(proj, axis=-1).astype(jnp.int32)        # the lattice direction closest to the edge's
        on = valid[..., None] & (k[..., None] == jnp.arange(3, dtype=jnp.int32))
        per = jnp.maximum(jnp.sum(on, axis=(0, 1), dtype=x.dtype), 1)
        spacing = jnp.sum(jnp.where(on, proj, 0), axis=(0, 1)) / per
        s = jnp.take_along_axis(mid @ axes / jnp.where(spacing > 0, spacing, 1), k[..., None], axis=-1)[..., 0]
        turn = (4 * jnp.pi * s)[..., None]                                           # period: half a spacing
        phase = jnp.arctan2(jnp.sum(jnp.where(on, jnp.sin(turn), 0), axis=(0, 1)),
                            jnp.sum(jnp.where(on, jnp.cos(turn), 0), axis=(0, 1))) / (4 * jnp.pi)
        parity = jnp.mod(jnp.floor(s - phase[k] + 0.25).astype(jnp.int32), 2)
        return jnp.left_shift(jnp.uint32(1), (k + 3 * parity).astype(jnp.uint32))

    return jax.lax.cond(hexagonal, bits, lambda _: jnp.zeros(nbr.shape, jnp.uint32), None)


def _color(nbr, preferred, rounds):
    """Edge colouring of the candidate graph by parallel greedy rounds.

    Each round, every uncoloured edge proposes its ``preferred`` colour (a uint32 bit
    per slot, see ``_lattice_preference``) if it is free at both its ends, else the
    lowest colour free at both; it takes it unless an edge of higher (hashed,
    unique) priority at one of its ends proposes the same colour.  Many edges per
    particle are coloured per round.  Both rows holding an edge decide identically.
    Returns (colour (N, K) int32, -1 for padding; whether edges were left uncoloured).
    """
    n = nbr.shape[0]
    i = jnp.arange(n, dtype=jnp.int32)[:, None]
    valid = nbr < n
    a, b = jnp.minimum(i, nbr), jnp.maximum(i, nbr)
    prio = _mix(a.astype(jnp.uint32) * jnp.uint32(n) + b.astype(jnp.uint32)) | jnp.uint32(1)
    nb = jnp.where(valid, nbr, 0)
    rev = jnp.argmax(nbr[nb] == i[:, :, None], axis=2)          # slot of the edge in the partner's row

    def one_round(carry):
        colour, used, k = carry
        unc = valid & (colour < 0)
        free = ~(used[:, None] | used[nb])
        lowest = free & (~free + jnp.uint32(1))
        low = jnp.where(unc, jnp.where((free & preferred) != 0, preferred, lowest), jnp.uint32(0))
        rival = unc[:, None, :] & (low[:, None, :] == low[:, :, None])
        best = jnp.max(jnp.where(rival, prio[:, None, :], jnp.uint32(0)), axis=2)
        mine = unc & (prio == best) & (low != 0)
        win = mine & mine[nb, rev]
        c = jax.lax.population_count(low - jnp.uint32(1)).astype(jnp.int32)
        colour = jnp.where(win, c, colour)
        used = used | jnp.sum(jnp.where(win, low, jnp.uint32(0)), axis=1, dtype=jnp.uint32)
        return colour, used, k + 1

    # rounds stop once every edge has a colour (a round then changes nothing): the
    # paper's pile needs about 10 of its 24
    def more(carry):
        colour, _, k = carry
        return (k < rounds) & jnp.any(valid & (colour < 0))

    init = (jnp.full(nbr.shape, -1, jnp.int32), jnp.zeros((n,), jnp.uint32), jnp.zeros((), jnp.int32))
    colour, _, _ = jax.lax.while_loop(more, one_round, init)
    return colour, jnp.any(valid & (colour < 0))


KEMPE_TRIES = 64
"""Edges above the target colour count that one ``_kempe`` pass tries to move down."""


def _kempe(partner, target, tries=KEMPE_TRIES):
    """Move edges of colours >= ``target`` into colours < ``target`` by Kempe-chain swaps.

    ``partner`` (C, N): the partner table (N for none).  For an edge (u, v) of a high
    colour, take a colour a < target free at u and b < target free at v.  The a/b
    chain from v (v - a - p1 - b - p2 - a ...) is a path, since v has no b edge; if
    it does not reach u, swapping a and b along it frees a at v, and the edge takes a
    (Vizing's argument; with a = b free at both ends the chain is v alone).  Every
    (a, b) pair is tried before the edge is left where it is.  The edges are taken one
    at a time (a sequential loop), and only if there are at most ``tries`` of them
    (the lattice-preferring rounds leave 15-20 on the paper's pile; a greedy colouring
    of another packing may leave hundreds, and then the target is out of reach).
    Returns the table.
    """
    n_col, n = partner.shape
    k = jnp.arange(n + 1, dtype=jnp.int32)
    row = jnp.arange(n_col, dtype=jnp.int32)
    low = row < target
    bad = (partner < n) & (jnp.arange(n, dtype=jnp.int32)[None, :] < partner) & (row[:, None] >= target)
    count = jnp.sum(bad, dtype=jnp.int32)
    # the particles holding them at their lower end, listed by a running count
    holds = jnp.any(bad, axis=0)
    slot = jnp.where(holds, jnp.cumsum(holds, dtype=jnp.int32) - 1, tries)
    us = jnp.zeros((tries,), jnp.int32).at[slot].set(jnp.arange(n, dtype=jnp.int32), mode="drop")

    def walk(p, v, a, b):
        def more(c):
            _, m, cur, col = c
            return (p[col, cur] < n) & (m < n)

        def extend(c):
            path, m, cur, col = c
            nxt = p[col, cur]
            return path.at[m + 1].set(nxt), m + 1, nxt, a + b - col

        path = jnp.full((n + 1,), n, jnp.int32).at[0].set(v)
        path, m, _, _ = jax.lax.while_loop(more, extend, (path, jnp.int32(0), v, a))
        return path, m

    def swapped(p, path, m, a, b, h, u, v):
        on = k <= m
        pv = jnp.where(on, path, n)                              # column n: a discarded ghost
        g = jnp.concatenate([p, jnp.full((n_col, 1), n, jnp.int32)], axis=1)
        g = g.at[a, pv].set(n).at[b, pv].set(n)                 # the chain's edges, cleared
        even = k % 2 == 0
        fwd, bwd = k < m, (k >= 1) & on
        nxt, prv = path[jnp.minimum(k + 1, n)], path[jnp.maximum(k - 1, 0)]
        # edge (j, j + 1) had colour a for even j, b for odd j: exchanged, written from both ends
        g = g.at[jnp.where(even, b, a), jnp.where(fwd, pv, n)].set(jnp.where(fwd, nxt, n))
        g = g.at[jnp.where(even, a, b), jnp.where(bwd, pv, n)].set(jnp.where(bwd, prv, n))
        g = g.at[h, u].set(n).at[h, v].set(n).at[a, u].set(v).at[a, v].set(u)
        return g[:, :n]

    def fix(p, h, u):
        v = p[h, u]
        fu, fv = low & (p[:, u] == n), low & (p[:, v] == n)

        def one_pair(c):
            p, _, left = c
            ab = jnp.argmax(left.reshape(-1)).astype(jnp.int32)
            a, b = ab // n_col, ab % n_col
            path, m = walk(p, v, a, b)
            ok = ~jnp.any(path == u)
            p = jax.lax.cond(ok, lambda p: swapped(p, path, m, a, b, h, u, v), lambda p: p, p)
            return p, ok, left.at[a, b].set(False)

        p, _, _ = jax.lax.while_loop(lambda c: ~c[1] & jnp.any(c[2]), one_pair,
                                     (p, jnp.bool_(False), fu[:, None] & fv[None, :]))
        return p

    def fix_particle(j, p):
        # its high edges, from the table as it came: no swap moves an edge above the target
        def one_edge(c):
            p, left = c
            h = jnp.argmax(left).astype(jnp.int32)
            return fix(p, h, us[j]), left.at[h].set(False)

        return jax.lax.while_loop(lambda c: jnp.any(c[1]), one_edge, (p, bad[:, us[j]]))[0]

    # more edges above the target than tries: the target is out of reach, spend nothing
    return jax.lax.fori_loop(0, jnp.where(count <= tries, jnp.sum(holds, dtype=jnp.int32), 0), fix_particle, partner)


def _structure(x, radius, skin, max_neighbors, max_per_cell, max_colors, color_rounds, colouring="greedy",
               wanted=True):
    """(partner (C, N), overflow bits) of a build at ``x``: integers only.  On a CPU
    backend by the compiled loop of ``_build`` (the same algorithm, about 6x faster on
    the paper's pile), which skips a batch's members that are not ``wanted`` (their
    results are to be dropped), elsewhere by ``_structure_xla``."""
    if jax.default_backend() != "cpu":
        return _structure_xla(x, radius, skin, max_neighbors, max_per_cell, max_colors, color_rounds, colouring)
    from ._native import registered
    sizes = jnp.stack([jnp.int32(max_neighbors), jnp.int32(max_per_cell), jnp.int32(max_colors),
                       jnp.int32(color_rounds), jnp.int32(colouring == "lattice"), jnp.asarray(wanted, jnp.int32)])
    out = (jax.ShapeDtypeStruct((max_colors, x.shape[0]), jnp.int32), jax.ShapeDtypeStruct((), jnp.int32))
    call = jax.ffi.ffi_call(registered("build", x.dtype), out, vmap_method="broadcast_all")
    return tuple(call(x, jnp.asarray(radius, x.dtype), jnp.asarray(skin, x.dtype), sizes))


def _structure_xla(x, radius, skin, max_neighbors, max_per_cell, max_colors, color_rounds, colouring="greedy"):
    """``_structure`` by vectorised operations (any backend).

    Each colour is one dense pass per sweep, so fewer colours make every sweep
    cheaper.  ``colouring`` (static): "greedy", the parallel greedy rounds alone; or
    "lattice", rounds that prefer each edge's lattice colour (``_lattice_preference``),
    then Kempe swaps towards Delta + 1 and Delta colours (Delta: the largest candidate
    count of a particle, a lower bound), the empty colours last.  On the paper's pile
    the first takes 9 colours, the second 6; the second's rebuild compiles about 1.5 s
    longer."""
    n = x.shape[0]
    nbr, bits = _candidates(x, radius, skin, max_per_cell, max_neighbors)
    lattice = colouring == "lattice"
    preferred = _lattice_preference(x, nbr) if lattice else jnp.zeros(nbr.shape, jnp.uint32)
    colour, uncoloured = _color(nbr, preferred, color_rounds)
    partner = _partner_table(nbr, colour, MAX_COLORS)
    if lattice:
        delta = jnp.max(jnp.sum(nbr < n, axis=1)).astype(jnp.int32)
        partner = jax.lax.fori_loop(0, 2, lambda j, p: _kempe(p, delta + 1 - j), partner)
        partner = partner[jnp.argsort(~jnp.any(partner < n, axis=1), stable=True)]
    # (greedy colours are contiguous from 0: nothing to move)
    over = uncoloured | jnp.any(partner[max_colors:] < n)
    return partner[:max_colors], jnp.asarray(bits | jnp.where(over, OVERFLOW_COLORS, 0), jnp.int32)


def _partner_table(nbr, colour, n_rows):
    """The partner table (n_rows, N) of neighbour rows ``nbr`` (N, K) and their edges'
    colours (N, K): each edge to its colour's row; padding (colour -1) falls off."""
    n = nbr.shape[0]
    i = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], nbr.shape)
    rows = jnp.where(colour < 0, n_rows, colour)
    return jnp.full((n_rows, n), n, jnp.int32).at[rows, i].set(nbr, mode="drop")


def _warm_source(old_partner, partner):
    """For each new slot (c, i): the old colour holding the same pair, C where it is new."""
    n = partner.shape[1]
    same = (old_partner[None, :, :] == partner[:, None, :]) & (partner[:, None, :] < n)   # (C, C_old, N)
    return jnp.where(jnp.any(same, axis=1), jnp.argmax(same, axis=1), old_partner.shape[0]).astype(jnp.int32)


def _carry(arr, src):
    """``arr`` (C_old, N) gathered at the old colours ``src`` (C, N); 0 where new."""
    return jnp.take_along_axis(jnp.concatenate([arr, jnp.zeros_like(arr[:1])]), src, axis=0)


def build(x, radius, n_walls, skin, max_neighbors, max_per_cell, max_colors, color_rounds, old=None,
          colouring="greedy"):
    """Build a ``ContactCache`` at positions ``x``; carry impulses over from ``old``."""
    n = x.shape[0]
    partner, bits = _structure(x, radius, skin, max_neighbors, max_per_cell, max_colors, color_rounds, colouring)
    dtype = x.dtype
    if old is None:
        pn = pt = jnp.zeros((max_colors, n), dtype)
        wall_pn = wall_pt = jnp.zeros((n_walls, n), dtype)
    else:
        # warm start by contact identity: same pair, whatever its new colour
        src = _warm_source(old.partner, partner)
        pn, pt = _carry(old.pn, src), _carry(old.pt, src)
        wall_pn, wall_pt = old.wall_pn, old.wall_pt
    x_lo = jnp.zeros_like(x) if old is None else old.x_lo
    return ContactCache(partner=partner, pn=pn, pt=pt, wall_pn=wall_pn, wall_pt=wall_pt, x_ref=x,
                        overflow=bits, x_lo=x_lo, skin=skin, max_neighbors=max_neighbors,
                        max_per_cell=max_per_cell, color_rounds=color_rounds, colouring=colouring)


def relative_spread(d):
    """Largest squared displacement in ``d`` (N, 2) less the mean displacement: pair
    distances change only by relative motion (walls are analytic), by less than twice
    the root of this."""
    # the mean as a product: a batch's reduction of an axis of 1562 ran 30x slower per member
    d = d - jnp.full((d.shape[0],), 1 / max(d.shape[0], 1), d.dtype) @ d
    return jnp.max(jnp.sum(d * d, axis=-1), initial=0.0)


def relative_drift(cache: ContactCache, x):
    """``relative_spread`` of the displacement since the last build: a pile falling as a
    block keeps its list."""
    return relative_spread(x - cache.x_ref)


def needs_rebuild(cache: ContactCache, x):
    return relative_drift(cache, x) > (0.5 * cache.skin) ** 2


def rebuild_if_needed(cache: ContactCache, x, radius, n_walls):
    """(cache, rebuilt): ``cache`` rebuilt at ``x`` when ``needs_rebuild``.

    The decision is a ``while_loop`` of at most one trip over integer,
    stop-gradient data, not a ``cond``: under ``vmap`` a ``cond`` turns into a
    select that rebuilds every member at every step, while a batched
    ``while_loop`` runs its body only when some member needs it (and keeps the
    others' lists).  The warm-start impulses move by a gather outside the loop,
    so reverse mode differentiates them and never the loop.
    """
    xs, rs = jax.lax.stop_gradient(x), jax.lax.stop_gradient(radius)      # integer results: no derivative
    args = (rs, cache.skin, cache.max_neighbors, cache.max_per_cell, cache.max_colors, cache.color_rounds,
            cache.colouring)
    n_colors, n = cache.partner.shape
    keep = jnp.broadcast_to(jnp.arange(n_colors, dtype=jnp.int32)[:, None], (n_colors, n))

    def body(carry):
        # the barrier ties the build to the loop: XLA would otherwise hoist it (its input,
        # xs, is loop-invariant) and, under vmap, run it every step whatever the predicate;
        # a batch's members that keep their lists (carry[0] False: their results are
        # dropped) are not built
        xb, _ = jax.lax.optimization_barrier((xs, carry[1]))
        partner, bits = _structure(xb, *args, wanted=carry[0])
        return False, partner, bits | cache.overflow, xs, _warm_source(cache.partner, partner), True

    _, partner, bits, x_ref, src, rebuilt = jax.lax.while_loop(
        lambda c: c[0], body, (needs_rebuild(cache, xs), cache.partner, cache.overflow, cache.x_ref, keep, False))
    # a step that kept its list keeps its impulses where they are (a batch: where every member did)
    pn, pt = jax.lax.cond(rebuilt, lambda: (_carry(cache.pn, src), _carry(cache.pt, src)),
                          lambda: (cache.pn, cache.pt))
    new = dataclasses.replace(cache, partner=partner, overflow=bits, x_ref=x_ref, pn=pn, pt=pt)
    return new, rebuilt


_build_jit = jax.jit(build, static_argnums=(2, 3, 4, 5, 6, 7), static_argnames=("colouring",))


def _cell_of(xs, rs, skin):
    """(N, 2) int: each concrete position's cell of side 2 r_max + skin (NumPy, on the host),
    so that every pair closer than r_i + r_j + skin lies in the same or adjacent cells."""
    return np.floor((xs - xs.min(axis=0)) / (2 * rs.max() + skin)).astype(np.int64)


def _near_pairs(xs, rs, skin):
    """(i, j, d): every ordered pair of distinct concrete positions closer than
    r_i + r_j + ``skin``, and d = x_j - x_i (NumPy, on the host).  Found through cells of
    2 r_max + skin, each particle against the nine cells around its own: memory and time
    follow N, not N^2 (a pair-by-pair matrix of 4000 particles is 256 MB)."""
    n = len(xs)
    cells = _cell_of(xs, rs, skin) + 1
    width = int(cells[:, 0].max()) + 2                   # a border column: no row wraps
    key = cells[:, 1] * width + cells[:, 0]
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    i_all, j_all = [], []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            target = key + dy * width + dx
            lo = np.searchsorted(sorted_key, target, "left")
            reps = np.searchsorted(sorted_key, target, "right") - lo
            i = np.repeat(np.arange(n), reps)
            first = np.repeat(np.cumsum(reps) - reps, reps)
            i_all.append(i)
            j_all.append(order[np.repeat(lo, reps) + np.arange(len(i)) - first])
    i, j = np.concatenate(i_all), np.concatenate(j_all)
    d = xs[j] - xs[i]
    cut = rs[i] + rs[j] + skin
    near = (np.sum(d * d, -1) < cut * cut) & (i != j)
    return i[near], j[near], d[near]


def _hexagonal(xs, rs, skin, sample=1000, pairs=None):
    """Whether the candidate pairs of concrete positions ``xs`` form a hexagonal packing:
    bond order |psi_6| > ``HEXATIC_MIN``, measured on the pairs of at most ``sample``
    evenly spaced particles (``pairs``: ``_near_pairs``'s, if at hand)."""
    i, _, d = _near_pairs(xs, rs, skin) if pairs is None else pairs
    rows = np.zeros(len(xs), bool)
    rows[np.unique(np.linspace(0, len(xs) - 1, min(sample, len(xs))).astype(int))] = True
    d = d[rows[i]]
    return len(d) > 0 and abs(np.mean(np.exp(6j * np.arctan2(d[:, 1], d[:, 0])))) > HEXATIC_MIN


def choose_colouring(solver, xs, rs, skin, pairs=None) -> str:
    """``solver.colouring``, or for None: "lattice" for a hexagonal packing of at least
    ``LATTICE_MIN_N`` particles, else "greedy" (where the longer compilation of the
    lattice colouring's rebuild would not pay for itself in a typical run).  ``pairs``:
    ``_near_pairs(xs, rs, skin)``, if at hand."""
    if solver.colouring is not None:
        return solver.colouring
    return "lattice" if len(xs) >= LATTICE_MIN_N and _hexagonal(xs, rs, skin, pairs=pairs) else "greedy"


def allocate(x, radius, n_walls, solver, old: ContactCache | None = None, v=None) -> ContactCache:
    """Size and build a cache from concrete positions (outside ``jit``).

    Capacities are measured on this configuration with headroom, unless the
    solver fixes them.  After an overflow, ``old`` (with its overflow bits set)
    is the cache to enlarge: each buffer that overflowed at least doubles, and
    its warm-start impulses are carried over.  ``v`` (velocities) lets the skin
    cover three steps of the fastest particle.
    """
    x = jnp.asarray(x)
    radius = jnp.asarray(radius)
    xs, rs = np.asarray(x, float), np.asarray(radius, float)
    bits = int(old.overflow) if old is not None else 0
    vmax = float(np.max(np.linalg.norm(np.asarray(v, float), axis=-1))) if v is not None else 0.0
    skin = solver.skin if solver.skin is not None else 0.4 * float(rs.max())
    skin = max(skin, 3.0 * vmax * solver.dt)
    if old is not None:
        skin = max(skin, old.skin * (2.0 if bits & OVERFLOW_SKIN else 1.0))
    cells = _cell_of(xs, rs, skin)
    _, occ = np.unique(cells[:, 1] * (cells[:, 0].max() + 1) + cells[:, 0], return_counts=True)
    colouring_open = old is None and solver.colouring is None and len(xs) >= LATTICE_MIN_N
    pairs = _near_pairs(xs, rs, skin) if len(xs) <= EXACT_COUNT_N or colouring_open else None
    if len(xs) <= EXACT_COUNT_N:
        nn = int(np.bincount(pairs[0], minlength=len(xs)).max())
    else:  # large N: bound the neighbours by the densest cell's block of nine
        nn = int(9 * occ.max())

    def size(fixed, measured, floor, prev, bit):
        val = fixed if fixed is not None else max(floor, int(measured * HEADROOM) + SLACK)
        if old is not None:
            val = max(val, 2 * prev if bits & bit else prev)
        return val

    k_cell = size(solver.max_per_cell, occ.max(), 4, old and old.max_per_cell, OVERFLOW_CELL)
    k_nbr = size(solver.max_neighbors, nn, 8, old and old.max_neighbors, OVERFLOW_NEIGHBORS)
    rounds = COLOR_ROUNDS if old is None else old.color_rounds * (2 if bits & OVERFLOW_COLORS else 1)
    colouring = old.colouring if old is not None else choose_colouring(solver, xs, rs, skin, pairs)
    trial = None
    if solver.max_colors is not None:
        k_col = solver.max_colors
    else:
        # colour once with every colour available, then keep what was used plus
        # headroom: each colour is one dense pass per sweep, so unused ones cost time
        trial = _build_jit(x, radius, n_walls, skin, k_nbr, k_cell, MAX_COLORS, rounds, colouring=colouring)
        used = int(np.max(np.where(np.asarray(trial.partner) < len(xs), np.arange(MAX_COLORS)[:, None], -1))) + 1
        k_col = used + 1      # one spare; a colour overflow regrows
        if old is None:
            # the colouring does not depend on how many colours are kept (they are the
            # lowest free ones, and none above ``used`` is taken), so the trial's first
            # rows are that build: keep them instead of compiling build again
            return dataclasses.replace(trial, partner=trial.partner[:k_col], pn=trial.pn[:k_col],
                                       pt=trial.pt[:k_col])
    if old is not None:
        k_col = max(k_col, 2 * old.max_colors if bits & OVERFLOW_COLORS else old.max_colors)
    k_col = min(MAX_COLORS, k_col)
    if bits & OVERFLOW_COLORS and old is not None and old.max_colors >= MAX_COLORS and old.color_rounds >= MAX_COLOR_ROUNDS:
        raise RuntimeError(f"the contact colouring needs more than {MAX_COLORS} colours; the packing is too dense "
                           "for the colouring's bit masks (reduce Solver.skin)")
    return _build_jit(x, radius, n_walls, skin, k_nbr, k_cell, k_col, rounds, old=old, colouring=colouring)
