"""The neighbour list's build (``_contacts._structure``) as one compiled loop (numba),
and the XLA FFI handler that calls it inside a compiled step (``_contacts`` binds it).

The same algorithm as the vectorised build, step for step: the sorted cell list and its
candidates, the lattice preference, the parallel greedy colouring rounds (each round
decided on the last round's colours, as the vectorised rounds are) and the Kempe swaps.
The positions arrive in float64 whatever the run's precision (one compilation serves
both), so a float32 run's candidates are decided on its positions without float32
rounding; the tables have equalled the vectorised build's on every state tested, in
either precision (the tests compare them).  On the paper's pile a build takes about
1.2 ms here against 6.9 ms for the vectorised one (XLA runs its rounds, sorts and Kempe
walks as hundreds of small ops), and its 0.1 s fall rebuilds 228 times
(docs/performance.md, session 17).  Cold compile: about 15 s, once (numba's cache).
"""

import numpy as np
from numba import carray, cfunc, njit

# numba takes these globals as constants when it compiles, and its cache notices only
# edits of this file: after changing one of them in ``_contacts``, touch this file
from ._contacts import (HEXATIC_MIN, KEMPE_TRIES, MAX_COLORS, OVERFLOW_CELL, OVERFLOW_COLORS, OVERFLOW_DOMAIN,
                        OVERFLOW_NEIGHBORS)
from ._loop import F32, F64, I32, I64, SIGNATURE, buffer, frame_buffers, pointer

__all__ = ["structure", "make_handler"]


@njit(inline="always")
def _mix(u):
    """``_contacts._mix``: a bijection of uint32."""
    u = np.uint32(u * np.uint32(0x9E3779B1))
    u = np.uint32(u ^ (u >> np.uint32(15)))
    u = np.uint32(u * np.uint32(0x85EBCA77))
    return np.uint32(u ^ (u >> np.uint32(13)))


@njit(inline="always")
def _bit(u):
    """The index of the one set bit of ``u``."""
    c = 0
    while u > np.uint32(1):
        u = np.uint32(u >> np.uint32(1))
        c += 1
    return c


@njit(inline="always")
def _first(a, v):
    """The first index of the sorted integers ``a`` holding a value >= ``v``."""
    lo, hi = 0, a.shape[0]
    while lo < hi:
        m = (lo + hi) >> 1
        if a[m] < v:
            lo = m + 1
        else:
            hi = m
    return lo


@njit(cache=True)
def _stable_order(key):
    """The indices that sort ``key`` stably (as ``jnp.argsort``): a bottom-up merge sort."""
    n = key.shape[0]
    a = np.empty(n, np.int64)
    b = np.empty(n, np.int64)
    for i in range(n):
        a[i] = i
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid, hi = min(lo + width, n), min(lo + 2 * width, n)
            i, j = lo, mid
            for k in range(lo, hi):
                if i < mid and (j >= hi or key[a[i]] <= key[a[j]]):
                    b[k] = a[i]
                    i += 1
                else:
                    b[k] = a[j]
                    j += 1
        a, b = b, a
        width *= 2
    return a


@njit(cache=True)
def _candidates(x, radius, skin, max_per_cell, max_neighbors):
    """``_contacts._candidates``: (nbr (N, K), overflow bits)."""
    n = x.shape[0]
    r_max, lo0, lo1 = radius[0], x[0, 0], x[0, 1]
    for i in range(n):
        r_max, lo0, lo1 = max(r_max, radius[i]), min(lo0, x[i, 0]), min(lo1, x[i, 1])
    h = 2 * r_max + skin
    cx = np.empty(n, np.int64)
    cy = np.empty(n, np.int64)
    fx_max = fy_max = 0.0
    for i in range(n):
        fx, fy = np.floor((x[i, 0] - lo0) / h), np.floor((x[i, 1] - lo1) / h)
        fx_max, fy_max = max(fx_max, fx), max(fy_max, fy)
        cx[i], cy[i] = int(fx), int(fy)
    ncx = int(fx_max) + 1
    bits = OVERFLOW_DOMAIN if (fy_max + 2) * (ncx + 2) > 2.0 ** 31 - 1 else 0
    key = np.empty(n, np.int64)
    for i in range(n):
        key[i] = cy[i] * ncx + cx[i]
    order = _stable_order(key)
    skeys = np.empty(n, np.int64)
    for i in range(n):
        skeys[i] = key[order[i]]
    # each cell's first entry in the sorted list: a table where the grid is small next to
    # N (a binary search per cell costs about 25 ns of mispredicted branches), else searched
    n_cells = (int(fy_max) + 2) * ncx
    table = n_cells <= 8 * n + 64
    first = np.zeros(n_cells + 1 if table else 0, np.int64)
    if table:
        for s in range(n):
            first[skeys[s] + 1] += 1
        for c in range(n_cells):
            first[c + 1] += first[c]
    nbr = np.full((n, max_neighbors), n, np.int32)
    over_cell = over_nbr = False
    for i in range(n):
        hits = 0
        xi0, xi1, ri = x[i, 0], x[i, 1], radius[i]
        for block in range(9):                     # the 3 x 3 cells around, row by row
            dy, dx = block // 3 - 1, block % 3 - 1
            if cx[i] + dx < 0 or cx[i] + dx >= ncx or cy[i] + dy < 0:
                continue
            k = (cy[i] + dy) * ncx + (cx[i] + dx)
            if table:
                start, count = first[k], first[k + 1] - first[k]
            else:
                start = _first(skeys, k)
                count = _first(skeys, k + 1) - start
            if count > max_per_cell:
                over_cell = True
            for m in range(min(count, max_per_cell)):
                j = order[start + m]
                d0, d1 = xi0 - x[j, 0], xi1 - x[j, 1]
                cut = ri + radius[j] + skin
                if d0 * d0 + d1 * d1 < cut * cut and j != i:
                    if hits < max_neighbors:
                        nbr[i, hits] = j
                    hits += 1
        if hits > max_neighbors:
            over_nbr = True
    if over_cell:
        bits |= OVERFLOW_CELL
    if over_nbr:
        bits |= OVERFLOW_NEIGHBORS
    return nbr, bits


@njit(inline="always")
def _sextuple(dx, dy):
    """``_contacts._sextuple``: (cos 6 theta, sin 6 theta) of the direction (dx, dy)."""
    r2 = dx * dx + dy * dy
    if not r2 > 0:
        return 1.0, 0.0
    c2, s2 = (dx * dx - dy * dy) / r2, 2 * dx * dy / r2
    return c2 * (c2 * c2 - 3 * s2 * s2), s2 * (3 * c2 * c2 - s2 * s2)


@njit(cache=True)
def _lattice_preference(x, nbr):
    """``_contacts._lattice_preference``: each edge's preferred colour bit (N, K), 0 for none."""
    n, kk = nbr.shape
    pref = np.zeros((n, kk), np.uint32)
    lo0, lo1 = x[0, 0], x[0, 1]
    for i in range(n):
        lo0, lo1 = min(lo0, x[i, 0]), min(lo1, x[i, 1])
    xs = np.empty((n, 2))
    for i in range(n):
        xs[i, 0], xs[i, 1] = x[i, 0] - lo0, x[i, 1] - lo1
    d = np.zeros((n, kk, 2))
    mid = np.zeros((n, kk, 2))
    psi_re = psi_im = 0.0
    count = 0
    for i in range(n):
        for k in range(kk):
            j = nbr[i, k]
            if j < n:
                a, b = min(i, j), max(i, j)
                d[i, k, 0], d[i, k, 1] = xs[b, 0] - xs[a, 0], xs[b, 1] - xs[a, 1]
                mid[i, k, 0], mid[i, k, 1] = 0.5 * (xs[a, 0] + xs[b, 0]), 0.5 * (xs[a, 1] + xs[b, 1])
                count += 1
                if i < j:           # both rows hold the edge: its sums' terms once, twice over
                    c6, s6 = _sextuple(d[i, k, 0], d[i, k, 1])
                    psi_re += 2 * c6
                    psi_im += 2 * s6
    count = max(count, 1)
    psi_re, psi_im = psi_re / count, psi_im / count
    if not psi_re * psi_re + psi_im * psi_im > HEXATIC_MIN ** 2:
        return pref
    theta0 = np.arctan2(psi_im, psi_re) / 6
    ax = np.empty((3, 2))
    for k in range(3):
        ax[k, 0], ax[k, 1] = np.cos(theta0 + k * (np.pi / 3)), np.sin(theta0 + k * (np.pi / 3))
    kdir = np.zeros((n, kk), np.int64)
    per = np.zeros(3)
    spacing = np.zeros(3)
    for i in range(n):
        for k in range(kk):
            if nbr[i, k] < n:
                best, arg = -1.0, 0
                for e in range(3):
                    proj = abs(d[i, k, 0] * ax[e, 0] + d[i, k, 1] * ax[e, 1])
                    if proj > best:
                        best, arg = proj, e
                kdir[i, k] = arg
                per[arg] += 1
                spacing[arg] += best
    for e in range(3):
        spacing[e] = spacing[e] / max(per[e], 1.0)
    s = np.zeros((n, kk))
    sin_sum, cos_sum = np.zeros(3), np.zeros(3)
    for i in range(n):
        for k in range(kk):
            if nbr[i, k] < n:
                e = kdir[i, k]
                sp = spacing[e] if spacing[e] > 0 else 1.0
                s[i, k] = (mid[i, k, 0] * ax[e, 0] + mid[i, k, 1] * ax[e, 1]) / sp
                if i < nbr[i, k]:
                    sin_sum[e] += 2 * np.sin(4 * np.pi * s[i, k])
                    cos_sum[e] += 2 * np.cos(4 * np.pi * s[i, k])
    phase = np.empty(3)
    for e in range(3):
        phase[e] = np.arctan2(sin_sum[e], cos_sum[e]) / (4 * np.pi)
    for i in range(n):
        for k in range(kk):
            if nbr[i, k] < n:
                e = kdir[i, k]
                parity = int(np.floor(s[i, k] - phase[e] + 0.25)) % 2
                pref[i, k] = np.uint32(1) << np.uint32(e + 3 * parity)
    return pref


@njit(cache=True)
def _color(nbr, preferred, rounds):
    """``_contacts._color``: (colour (N, K), -1 for padding; whether edges were left uncoloured).
    Each round visits only the slots still uncoloured (a work list, by row); an edge's
    rivals are the slots of its row proposing the same colour, whose best priority a
    table per colour holds (not K x K comparisons)."""
    n, kk = nbr.shape
    colour = np.full((n, kk), -1, np.int32)
    used = np.zeros(n, np.uint32)
    prio = np.zeros((n, kk), np.uint32)
    rev = np.zeros((n, kk), np.int64)
    wi = np.empty(n * kk, np.int64)              # the uncoloured slots (wi, wk), by row
    wk = np.empty(n * kk, np.int64)
    left = 0
    for i in range(n):
        for k in range(kk):
            j = nbr[i, k]
            if j < n:
                a, b = min(i, j), max(i, j)
                prio[i, k] = _mix(np.uint32(np.uint32(a) * np.uint32(n) + np.uint32(b))) | np.uint32(1)
                if i < j:
                    for m in range(kk):
                        if nbr[j, m] == i:
                            rev[i, k], rev[j, m] = m, k
                            break
                wi[left], wk[left] = i, k
                left += 1
    low = np.zeros((n, kk), np.uint32)
    bit = np.zeros((n, kk), np.int64)
    mine = np.zeros((n, kk), np.bool_)
    best = np.zeros(32, np.uint32)
    r = 0
    while r < rounds and left > 0:
        for w in range(left):
            i, k = wi[w], wk[w]
            free = np.uint32(~(used[i] | used[nbr[i, k]]))
            lowest = np.uint32(free & np.uint32(~free + np.uint32(1)))
            low[i, k] = preferred[i, k] if free & preferred[i, k] != 0 else lowest
            bit[i, k] = _bit(low[i, k])
        w = 0
        while w < left:                          # row by row: the best proposal of each colour
            i = wi[w]
            e = w
            while e < left and wi[e] == i:
                k = wk[e]
                if low[i, k] != 0:
                    best[bit[i, k]] = max(best[bit[i, k]], prio[i, k])
                e += 1
            for h in range(w, e):
                k = wk[h]
                mine[i, k] = low[i, k] != 0 and prio[i, k] == best[bit[i, k]]
            for h in range(w, e):
                best[bit[i, wk[h]]] = 0
            w = e
        for w in range(left):
            i, k = wi[w], wk[w]
            if mine[i, k] and mine[nbr[i, k], rev[i, k]]:
                colour[i, k] = bit[i, k]
        kept = 0
        for w in range(left):
            i, k = wi[w], wk[w]
            mine[i, k] = False
            if colour[i, k] >= 0:
                used[i] |= low[i, k]
            else:
                wi[kept], wk[kept] = i, k
                kept += 1
        left = kept
        r += 1
    return colour, left > 0


@njit(cache=True)
def _walk(p, v, a, b, path):
    """The a/b chain from v: its vertices ``path[:m + 1]``; returns m."""
    n = p.shape[1]
    path[0] = v
    m, cur, col = 0, v, a
    while p[col, cur] < n and m < n:
        nxt = p[col, cur]
        m += 1
        path[m] = nxt
        cur = nxt
        col = a + b - col
    return m


@njit(cache=True)
def _kempe(p, target, tries):
    """``_contacts._kempe``, in place on the partner table ``p`` (C, N)."""
    n_col, n = p.shape
    bad = np.zeros((n_col, n), np.bool_)
    count = 0
    us = np.zeros(tries, np.int64)
    held = 0
    for u in range(n):
        holds = False
        for h in range(n_col):
            if p[h, u] < n and u < p[h, u] and h >= target:
                bad[h, u] = True
                count += 1
                holds = True
        if holds:
            if held < tries:
                us[held] = u
            held += 1
    if count > tries:
        return
    path = np.empty(n + 1, np.int64)
    fu, fv = np.zeros(n_col, np.bool_), np.zeros(n_col, np.bool_)
    for jj in range(held):
        u = us[jj]
        for h in range(n_col):
            if not bad[h, u]:
                continue
            v = p[h, u]
            for c in range(n_col):
                fu[c] = c < target and p[c, u] == n
                fv[c] = c < target and p[c, v] == n
            done = False
            for a in range(n_col):
                if done or not fu[a]:
                    continue
                for b in range(n_col):
                    if not fv[b]:
                        continue
                    m = _walk(p, v, a, b, path)
                    ok = True
                    for q in range(m + 1):
                        if path[q] == u:
                            ok = False
                    if ok:
                        # the chain's edges exchange colours a and b, then (u, v) takes a
                        for q in range(m + 1):
                            p[a, path[q]] = n
                            p[b, path[q]] = n
                        for q in range(m):
                            c = b if q % 2 == 0 else a
                            p[c, path[q]] = path[q + 1]
                            p[c, path[q + 1]] = path[q]
                        p[h, u] = n
                        p[h, v] = n
                        p[a, u] = v
                        p[a, v] = u
                        done = True
                        break


@njit(cache=True)
def _holds(row, n):
    """Whether a partner table's ``row`` holds an edge."""
    for j in range(row.shape[0]):
        if row[j] < n:
            return True
    return False


@njit(cache=True)
def structure(x, radius, skin, max_neighbors, max_per_cell, max_colors, color_rounds, lattice, out):
    """``_contacts._structure`` into ``out`` (max_colors, N) int32; returns the overflow bits."""
    n, kk = x.shape[0], max_neighbors
    nbr, bits = _candidates(x, radius, skin, max_per_cell, max_neighbors)
    preferred = _lattice_preference(x, nbr) if lattice else np.zeros((n, kk), np.uint32)
    colour, uncoloured = _color(nbr, preferred, color_rounds)
    p = np.empty((MAX_COLORS, n), np.int32)
    for c in range(MAX_COLORS):
        for i in range(n):
            p[c, i] = n
    for i in range(n):
        for k in range(kk):
            if colour[i, k] >= 0:
                p[colour[i, k], i] = nbr[i, k]
    if lattice:
        delta = 0
        for i in range(n):
            count = 0
            for k in range(kk):
                count += nbr[i, k] < n
            delta = max(delta, count)
        for j in range(2):
            _kempe(p, delta + 1 - j, KEMPE_TRIES)
    # the rows holding an edge first, in order (greedy colours are contiguous from 0)
    rows = np.empty(MAX_COLORS, np.int64)
    m = 0
    for c in range(MAX_COLORS):
        if _holds(p[c], n):
            rows[m] = c
            m += 1
    over = uncoloured or m > max_colors
    for c in range(min(m, max_colors)):
        for i in range(n):
            out[c, i] = p[rows[c], i]
    for c in range(m, max_colors):
        for i in range(n):
            out[c, i] = n
    return bits | (OVERFLOW_COLORS if over else 0)


N_ARGS, N_RETS = 4, 2
"""Operands: positions (N, 2) and radii (N,) in the run's precision, the skin (a scalar
of it) and the sizes (max_neighbors, max_per_cell, max_colors, color_rounds, lattice,
wanted) as int32; results: the partner table (max_colors, N) int32 and the overflow bits
(int32), each with any leading batch axes of the positions.  A member not ``wanted`` is not
built (its results are empty slots and no bits): a batched rebuild's members that keep
their lists (``_contacts.rebuild_if_needed``)."""


@njit(cache=True)
def _floats(args, k, start, out):
    """Elements start.. of operand k (float32 or float64, as its buffer says) into ``out`` (float64, 1-D)."""
    addr = buffer(args, k)[0]
    if carray(pointer(args[k], I32), 6)[4] == 11:        # XLA_FFI_Buffer's dtype (at word 2): F32
        src = carray(pointer(addr, F32), start + out.shape[0])
        for e in range(out.shape[0]):
            out[e] = src[start + e]
    else:
        src64 = carray(pointer(addr, F64), start + out.shape[0])
        for e in range(out.shape[0]):
            out[e] = src64[start + e]


@njit(cache=True)
def _run(args, rets):
    """Every member of the batch, one after another, in float64."""
    d_x = buffer(args, 0)[1]
    nb = 1
    for a in range(d_x.size - 2):
        nb *= d_x[a]
    n = d_x[d_x.size - 2]
    sizes = carray(pointer(buffer(args, 3)[0], I32), nb * 6)
    bits = carray(pointer(buffer(rets, 1)[0], I32), nb)
    flat, r, skin = np.empty(2 * n), np.empty(n), np.empty(1)
    x = flat.reshape((n, 2))
    for b in range(nb):
        k_nbr, k_cell, k_col = np.int64(sizes[6 * b]), np.int64(sizes[6 * b + 1]), np.int64(sizes[6 * b + 2])
        rounds, lattice, wanted = np.int64(sizes[6 * b + 3]), sizes[6 * b + 4], sizes[6 * b + 5]
        out = carray(pointer(buffer(rets, 0)[0] + 4 * b * k_col * n, I32), (k_col, n))
        if wanted == 0:
            out[:, :] = n
            bits[b] = 0
            continue
        _floats(args, 0, b * 2 * n, flat)
        _floats(args, 1, b * n, r)
        _floats(args, 2, b, skin)
        bits[b] = structure(x, r, skin[0], k_nbr, k_cell, k_col, rounds, lattice != 0, out)


@njit(cache=True)
def _handle(frame):
    execute, args, rets = frame_buffers(frame)
    if execute:
        _run(carray(pointer(args, I64), N_ARGS), carray(pointer(rets, I64), N_RETS))
    return 0


def make_handler(dtype):
    """The XLA_FFI_Handler of the build, for positions of either precision (the build
    itself runs in float64): one compilation serves both."""
    @cfunc(SIGNATURE, cache=True)
    def build_handler(frame):
        return _handle(frame)
    return build_handler
