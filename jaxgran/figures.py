"""The paper's Figures 1-7 (Luding, Duran, Clement, Rajchenbach 1996) from a run's records.

Each ``figureN(records, scene, ...)`` returns ``(fig, data)``: a matplotlib
``Figure`` (object API, never pyplot, nothing shown; save it with
``jaxgran.io.atomic_savefig``) and ``data``, a dict of NumPy arrays -- the
numbers behind the figure, ready for ``np.savez(path, **data)``.  Times are
in s and must be output times of the records (see ``jaxgran.observables``);
particles are the paper's numbers #k (index k - 1, ``scenes.paper_index``).

``FIGURES`` maps 1..7 to the functions; ``required_records(n)`` and
``required_every(n)`` say what a run must record, and how often, for figure n.
"""

from __future__ import annotations

import numpy as np

from . import observables as ob
from .records import need, time_index
from . import plotting
from .scenes import PAPER_TRACKED, paper_index

__all__ = ["figure1", "figure2", "figure3", "figure4", "figure5", "figure6", "figure7", "FIGURES",
           "required_records", "required_every"]

_PAIRS = PAPER_TRACKED


def _indices(numbers, n):
    return np.array([paper_index(int(k), n=n) for k in np.atleast_1d(numbers)], dtype=np.int64)


def _frames(records, times):
    times = np.atleast_1d(np.asarray(times, float))
    if times.size == 0:
        raise ValueError("times must name at least one output time")
    return [ob.frame_index(records, t) for t in times]


def _figure(figsize, ncols=1, **kw):
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(1, ncols, **kw)


def figure1(records, scene, times, highlight=PAPER_TRACKED[:1], *, window: float = 1e-3, vmax: float = 10.0):
    """Fig. 1b: snapshots at ``times`` side by side, particles in grey by N_c, the
    collisions per ms over the last ``window`` (``observables.recent_collision_rate``):
    black 0, white >= ``vmax`` (the caption's 10; the text says twenty).  A small
    red bar right of each frame marks the height of each ``highlight`` particle
    (paper numbers).  Needs records "states" and "impacts".

    data: t (F,) s, x (F, N, 2) m, n_c (F, N) 1/ms, highlight (P,) paper numbers,
    z_highlight (F, P) m.
    """
    x = need(records, "x").astype(float)
    tt = need(records, "t").astype(float)
    frames = _frames(records, times)
    n = x.shape[1]
    marks = _indices(highlight, n) if len(np.atleast_1d(highlight)) else np.zeros(0, np.int64)
    n_c = np.stack([ob.recent_collision_rate(records, tt[k], window) for k in frames])
    colours = np.zeros((len(tt), n))
    colours[frames] = n_c
    fig, ax = _figure((1.6 * len(frames) + 1.5, 6.0))
    plotting.plot_snapshots(records, scene, tt[frames], ax=ax, color_by=colours, cmap="gray", vmin=0.0,
                            vmax=vmax, colorbar=False)
    layout = plotting.snapshot_offsets(records, scene, tt[frames])
    z = x[frames][:, marks, 1]
    width = layout.right - layout.left
    names = ", ".join(f"#{int(k)}" for k in np.atleast_1d(highlight))
    for j in range(len(frames)):
        x0 = layout.right + layout.shifts[j]
        for zz in z[j]:
            ax.plot([x0 + 0.05 * width, x0 + 0.25 * width], [zz, zz], color="red", lw=1.5)
    if len(marks):
        ax.set_xlabel(f"red tick right of each frame: the height of {names}", fontsize=8, color="red")
    mappable = next(c for c in ax.collections if c.get_array() is not None)
    fig.colorbar(mappable, ax=ax, label=f"collisions per ms (last {window * 1e3:g} ms)", shrink=0.6)
    data = {"t": tt[frames], "x": x[frames], "n_c": n_c, "highlight": np.atleast_1d(np.asarray(highlight, int)),
            "z_highlight": z}
    return fig, data


def figure2(records, scene, particle: int = PAPER_TRACKED[0]):
    """Fig. 2: the vertical velocity V_z and the paper's surface velocity
    omega r = -omega r (``observables.track``; V_z = omega r when the contact
    point sticks on the right wall) of one particle against t, with the free
    fall line g_y (t - t0) (from rest at the first output time) and zero.
    Needs record "states".

    data: t (K+1,) s, v_z, omega_r, free_fall (K+1,) m/s, particle () number.
    """
    n = need(records, "x").shape[1]
    tr = ob.track(records, scene, _indices(particle, n))
    t = tr["t"]
    free = float(scene.gravity[1]) * (t - t[0])
    fig, ax = _figure((6.0, 4.0))
    ax.plot(t, tr["v_z"][:, 0], color="k", label="$V_z$")
    ax.plot(t, tr["omega_r"][:, 0], color="k", ls="--", label=r"$\omega r$")
    ax.plot(t, free, color="0.5", lw=0.8, label="$-g t$")
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("velocity (m/s)")
    ax.set_title(f"particle #{int(particle)}", fontsize=9)
    ax.legend(fontsize=8)
    return fig, {"t": t, "v_z": tr["v_z"][:, 0], "omega_r": tr["omega_r"][:, 0], "free_fall": free,
                 "particle": np.asarray(int(particle))}


def figure3(records, scene, particles=_PAIRS):
    """Fig. 3: the angular velocities omega (rad/s, counter-clockwise positive)
    of ``particles`` (paper numbers) against t.  Needs record "states".

    data: t (K+1,) s, omega (K+1, P) rad/s, particles (P,) numbers.
    """
    n = need(records, "x").shape[1]
    tr = ob.track(records, scene, _indices(particles, n))
    fig, ax = _figure((6.0, 4.0))
    for j, k in enumerate(np.atleast_1d(particles)):
        ax.plot(tr["t"], tr["omega"][:, j], label=f"#{int(k)}")
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\omega$ (rad/s)")
    ax.legend(fontsize=8)
    return fig, {"t": tr["t"], "omega": tr["omega"], "particles": np.atleast_1d(np.asarray(particles, int))}


def figure4(records, scene, particles=_PAIRS):
    """Fig. 4: N_c, collisions per particle per ms (``observables.collision_rate``;
    in CD: impacts), of ``particles`` against t, log-lin; each bin is drawn at
    its midpoint and bins without a collision are left out of the log plot
    (kept as 0 in ``data``).  Needs record "impacts".

    data: t (K,) s bin midpoints, t_bins (K+1,) s, n_c (K, P) 1/ms, particles (P,).
    """
    rate = ob.collision_rate(records)
    p = _indices(particles, rate.shape[1])
    tb = need(records, "t_bins").astype(float)
    mid = 0.5 * (tb[1:] + tb[:-1])
    n_c = rate[:, p]
    fig, ax = _figure((6.0, 4.0))
    for j, k in enumerate(np.atleast_1d(particles)):
        ax.plot(mid, np.where(n_c[:, j] > 0, n_c[:, j], np.nan), marker=".", ms=3, label=f"#{int(k)}")
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("$N_c$ (1/ms)")
    ax.legend(fontsize=8)
    return fig, {"t": mid, "t_bins": tb, "n_c": n_c, "particles": np.atleast_1d(np.asarray(particles, int))}


def _common_edges(z_sets, dz):
    z0 = min(float(np.nanmin(z)) for z in z_sets)
    top = max(float(np.nanmax(z)) for z in z_sets)
    return z0, z0 + (np.floor((top - z0) / dz) + 1) * dz


def figure5(records, scene, times=(0.05, 0.06, 0.08), *, dz: float = 2e-3):
    """Fig. 5: K(z), the mean |v|^2 (m^2/s^2, mass disregarded, relative to the
    walls) of the particles in [z, z + dz) (``observables.kinetic_profile``,
    dz = 2 mm as in the paper) at ``times``, on layers shared by all times; a
    dotted vertical line marks the pile's bottom (lowest centre) at each time.
    Needs record "states".

    data: times (T,) s, z_edges (L+1,) m, K (T, L) m^2/s^2 (NaN: empty layer),
    count (T, L), z_bottom (T,) m.
    """
    x = need(records, "x").astype(float)
    frames = _frames(records, times)
    tt = need(records, "t").astype(float)[frames]
    z0, z1 = _common_edges([x[k, :, 1] for k in frames], dz)
    prof = [ob.kinetic_profile(records, t, dz=dz, z0=z0, z1=z1) for t in tt]
    edges = prof[0][0]
    kin = np.stack([p[1] for p in prof])
    count = np.stack([p[2] for p in prof])
    bottom = np.array([np.nanmin(x[k, :, 1]) for k in frames])
    mid = 0.5 * (edges[1:] + edges[:-1])
    fig, ax = _figure((6.0, 4.0))
    for j, t in enumerate(tt):
        line, = ax.plot(mid, kin[j], marker=".", label=f"t = {t:.3g} s")
        ax.axvline(bottom[j], color=line.get_color(), ls=":", lw=0.8)
    ax.set_xlabel("z (m)")
    ax.set_ylabel("K (m$^2$/s$^2$)")
    ax.legend(fontsize=8)
    return fig, {"times": tt, "z_edges": edges, "K": kin, "count": count, "z_bottom": bottom}


def figure6(records, scene, times=(0.02, 0.05, 0.06), *, window: float = 5e-3, dz: float | None = None):
    """Fig. 6: the particle pressure pp(z) (eq. 4: sum of |dP_n| over the
    particles of a layer over [t, t + window), ``observables.pressure_profile``;
    the paper's dz = sqrt(3) d with d = 2 max radius, window 5 ms) at ``times``,
    log-lin, on layers shared by all times (empty layers are left out of the
    log plot, 0 in ``data``).  Needs records "states" and "impulse".

    data: times (T,) s, z_edges (L+1,) m, pp (T, L) kg m/s, window () s.
    """
    x = need(records, "x").astype(float)
    tb = need(records, "t_bins").astype(float)
    frames = _frames(records, times)
    tt = need(records, "t").astype(float)[frames]
    d = 2 * float(np.max(np.asarray(scene.radius, float)))
    dz = np.sqrt(3) * d if dz is None else dz
    spans = []
    for t in tt:
        k0 = time_index(tb, t)
        k1 = time_index(tb, tb[k0] + window, "t + window")
        spans.append(x[k0:max(k1, k0 + 1), :, 1])
    z0, z1 = _common_edges(spans, dz)
    prof = [ob.pressure_profile(records, t, window=window, dz=dz, z0=z0, z1=z1) for t in tt]
    edges = prof[0][0]
    pp = np.stack([p[1] for p in prof])
    mid = 0.5 * (edges[1:] + edges[:-1])
    fig, ax = _figure((6.0, 4.0))
    for j, t in enumerate(tt):
        ax.plot(mid, np.where(pp[j] > 0, pp[j], np.nan), marker=".", label=f"t = {t:.3g} s")
    ax.set_yscale("log")
    ax.set_xlabel("z (m)")
    ax.set_ylabel(r"pp = $\Sigma |\Delta P_n|$ (kg m/s)")
    ax.legend(fontsize=8)
    return fig, {"times": tt, "z_edges": edges, "pp": pp, "window": np.asarray(float(window))}


def figure7(records, scene, times, *, delta: float = 1e-3, arrow_scale: float | None = None):
    """Fig. 7: (a) the spin map at ``times[0]`` (``observables.spin_map``: black
    clockwise, white counter-clockwise, grey no spin) and (b) snapshots at each
    of ``times`` with, from each particle, the line of its velocity change by
    collisions over the last ``delta`` (1 ms), dv = v(t) - v(t - delta) - g delta
    (``observables.velocity_change``), drawn ``arrow_scale`` m long per m/s
    (default: the 95th percentile of |dv| drawn two diameters long), with a
    scale arrow (quiverkey) above the panel; each frame's lines are clipped to
    its box.  Needs record "states".

    data: t_spin () s, spin (N,) int, times (T,) s, x (T, N, 2) m, dv (T, N, 2) m/s,
    arrow_scale () m per m/s.
    """
    x = need(records, "x").astype(float)
    frames = _frames(records, times)
    tt = need(records, "t").astype(float)[frames]
    spin = ob.spin_map(records, tt[0])
    dv = np.stack([ob.velocity_change(records, scene, t - delta, delta) for t in tt])
    fig, (ax_a, ax_b) = _figure((1.6 * (len(frames) + 1) + 2.0, 6.0), ncols=2,
                                gridspec_kw={"width_ratios": [1, len(frames)]})
    n = x.shape[1]
    spins = np.zeros((len(need(records, "t")), n))
    spins[frames[0]] = spin
    plotting.plot_snapshots(records, scene, tt[:1], ax=ax_a, color_by=spins, cmap="gray", vmin=-1.0, vmax=1.0,
                            colorbar=False)
    ax_a.set_title("(a) spin: black clockwise", fontsize=8, pad=14)
    if arrow_scale is None:
        big = float(np.percentile(np.linalg.norm(dv, axis=-1), 95))
        arrow_scale = 4 * float(np.max(np.asarray(scene.radius, float))) / big if big > 0 else 1.0
    plotting.plot_snapshots(records, scene, tt, ax=ax_b, color_by=np.zeros(n), cmap="gray_r", vmin=0.0,
                            vmax=1.0, colorbar=False)
    layout = plotting.snapshot_offsets(records, scene, tt)
    from matplotlib.patches import Rectangle

    y0, y1 = ax_b.get_ylim()
    width = layout.right - layout.left
    arrows = None
    for j, k in enumerate(frames):
        xy = x[k] + [layout.shifts[j], 0.0]
        arrows = ax_b.quiver(xy[:, 0], xy[:, 1], dv[j, :, 0], dv[j, :, 1], angles="xy", scale_units="xy",
                             scale=1.0 / arrow_scale, width=0.0025, headwidth=3, headlength=3.5,
                             headaxislength=3, minlength=0, color="k")
        # each frame's lines stay inside its own box, not across into the next frame
        arrows.set_clip_path(Rectangle((layout.left + layout.shifts[j], y0), width, y1 - y0,
                                       transform=ax_b.transData))
    if arrows is not None:
        big = float(np.percentile(np.linalg.norm(dv, axis=-1), 95))
        key = _round_down(big) if big > 0 else 1.0
        ax_b.quiverkey(arrows, 0.98, 1.005, key, f"{key:g} m/s", labelpos="W", coordinates="axes",
                       fontproperties={"size": 7})
    ax_b.set_title(f"(b) velocity change over the last {delta * 1e3:g} ms", fontsize=8, pad=14)
    return fig, {"t_spin": np.asarray(tt[0]), "spin": spin, "times": tt, "x": x[frames], "dv": dv,
                 "arrow_scale": np.asarray(float(arrow_scale))}


def _round_down(v):
    """The largest of 1, 2, 5 times a power of ten not above ``v`` > 0."""
    p = 10.0 ** np.floor(np.log10(v))
    return float(max(m * p for m in (1, 2, 5) if m * p <= v * (1 + 1e-12)))


FIGURES = {1: figure1, 2: figure2, 3: figure3, 4: figure4, 5: figure5, 6: figure6, 7: figure7}

_RECORDS = {1: ("states", "impacts"), 2: ("states",), 3: ("states",), 4: ("impacts",), 5: ("states",),
            6: ("states", "impulse"), 7: ("states",)}

# The largest output interval (s) for which the figure is what the paper shows: N_c
# "during the last millisecond" (1), stick-slip episodes of a few ms (2, 3), N_c per ms
# (4), the 1 ms velocity change (7); K(z) needs only its times 0.05, 0.06, 0.08 s (5);
# pp assigns each bin to the layer at the bin's start, so bins well under the 5 ms
# window (6).
_EVERY = {1: 1e-3, 2: 1e-3, 3: 1e-3, 4: 1e-3, 5: 1e-2, 6: 1e-3, 7: 1e-3}


def _number(number):
    if isinstance(number, bool) or not isinstance(number, (int, np.integer)) or int(number) not in FIGURES:
        raise ValueError(f"figure number must be one of {sorted(FIGURES)}, got {number!r}")
    return int(number)


def required_records(number) -> tuple:
    """The ``record=`` entries figure ``number`` needs."""
    return _RECORDS[_number(number)]


def required_every(number) -> float:
    """The largest output interval ``every`` (s) figure ``number`` works with at
    its default times (a finer interval dividing it is fine)."""
    return _EVERY[_number(number)]
