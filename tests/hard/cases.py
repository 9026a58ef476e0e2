"""The hard cases of issue 4, defined once: used by ``tests/hard/test_*.py`` and by
``benchmarks/reports/stability_report.py``.

A ``Case`` is a scene, a solver and a run length, the tolerances of the generic
checks (no NaN/Inf, total energy never above its start, overlaps bounded), and a
case-specific expectation.  ``run(case)`` simulates it in the current precision
(float32, or float64 under ``jax_enable_x64``) and measures everything in NumPy
float64; ``checks(result)`` returns (what, passed, number) for each assertion.

Energy is E = sum(m |v|^2 / 2 + q m r^2 omega^2 / 2 - m g.x): kinetic (with
rotation) plus potential, so gravity's work is included.  Its tolerance is a
fraction of E_ref = sum(m |g| d), the energy that lifts every sphere by its own
diameter.  Overlaps are ``records['info']['max_overlap']`` over the smallest d.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import jax.numpy as jnp
import numpy as np

import jaxgran as jg
from jaxgran import observables as ob
from jaxgran import scenes

D = 1e-3                                   # diameter of the standard sphere, m
R = D / 2
RHO = 2500.0
G = 9.81
MASS = RHO * 4.0 / 3.0 * math.pi * R ** 3  # 1 mm glass sphere, kg
PILE_N = 200                               # the small pile: 10 rows of 20/19 in a 20.2 d box
CD = jg.Solver(dt=1e-5, sweeps=20)
TALL = jg.Solver(dt=1e-5, sweeps=60, accelerate=True)     # for piles ~1000 layers high


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    claim: str                     # the case-specific expectation, in words (for the report)
    build: Callable[[], tuple]     # () -> (scene, params, state)
    t_end: float
    every: float
    solver: jg.Solver = CD
    overlap_tol: float = 0.01      # max overlap, fraction of d
    energy_tol: float = 0.01       # max(E(t) - E(0)), fraction of E_ref
    expect: Optional[Callable[["Result"], tuple[bool, float, str]]] = None
    engine: str = "cd"             # "cd" or "ed"
    record: tuple = ("states",)
    ed_kw: tuple = ()


@dataclasses.dataclass
class Result:
    case: Case
    scene: jg.Scene
    params: jg.Params
    state0: jg.State
    final: jg.State
    rec: dict
    dtype: str

    # --- measured quantities, NumPy float64 ---------------------------------------------
    @property
    def m(self):
        return np.asarray(self.scene.mass, float)

    @property
    def r(self):
        return np.asarray(self.scene.radius, float)

    def kinetic(self):
        """(K+1,) kinetic energy incl. rotation at the recorded times."""
        e = ob.energies(self.rec, self.scene)
        return e["kinetic"] + e["rotational"]

    def energy(self):
        return ob.energies(self.rec, self.scene)["total"]

    @property
    def e_ref(self):
        return float(np.sum(self.m) * math.hypot(*self.scene.gravity) * 2 * self.r.max()) or 1.0

    def energy_gain(self):
        """max over the run of E(t) - E(0), in units of E_ref."""
        e = self.energy()
        return float(np.max(e - e[0]) / self.e_ref)

    def max_overlap(self):
        """the worst overlap of the run, in units of the smallest d."""
        return float(self.rec["info"]["max_overlap"]) / (2 * self.r.min())

    def finite(self):
        arrays = [self.final.x, self.final.v, self.final.omega]
        arrays += [v for k, v in self.rec.items() if isinstance(v, np.ndarray)]
        return all(np.all(np.isfinite(np.asarray(a, float))) for a in arrays)

    def com(self):
        """(K+1, 2) centre of mass at the recorded times."""
        c = ob.centre_of_mass(self.rec, self.scene)
        return np.stack([c["x"], c["z"]], axis=-1)

    def t(self):
        return np.asarray(self.rec["t"], float) - float(self.rec["t"][0])


_RUNS: dict = {}


def run(case: Case) -> Result:
    """Simulate ``case`` in the current precision (runs are memoised per precision: several
    tests read one run)."""
    import jax
    key = (case.build, case.solver, case.t_end, case.every, case.engine, case.record, case.ed_kw,
           bool(jax.config.jax_enable_x64))
    if key not in _RUNS:
        _RUNS[key] = _run(case)
    res = _RUNS[key]
    return dataclasses.replace(res, case=case)


def _run(case: Case) -> Result:
    scene, params, state = case.build()
    if case.engine == "cd":
        # one chunk for the whole run: a remainder chunk would be a second program to compile
        n_steps = round(case.t_end / case.solver.dt)
        final, rec = jg.simulate(scene, params, state, case.solver, case.t_end, record=case.record,
                                 every=case.every, chunk_steps=max(2000, n_steps))
    else:
        import jaxgran.ed as ed
        final, rec = ed.simulate(scene, params, state, case.t_end, record=case.record, every=case.every,
                                 **dict(case.ed_kw))
    return Result(case, scene, params, state, final, rec, str(np.asarray(state.x).dtype))


def checks(res: Result):
    """[(what, passed, number)] : the generic checks, then the case's own."""
    c = res.case
    gain, ov = res.energy_gain(), res.max_overlap()
    out = [("no NaN/Inf in the final state and records", res.finite(), float("nan")),
           (f"energy gain <= {c.energy_tol:g} E_ref", gain <= c.energy_tol, gain),
           (f"max overlap <= {c.overlap_tol:g} d", ov <= c.overlap_tol, ov)]
    if c.expect is not None:
        ok, val, what = c.expect(res)
        out.append((what, bool(ok), float(val)))
    return out


def assert_case(res: Result):
    failed = [f"{what}: {val:.4g}" for what, ok, val in checks(res) if not ok]
    assert not failed, f"{res.case.name} ({res.dtype}) failed: " + "; ".join(failed)


# --- scenes ---------------------------------------------------------------------------------

def falling(**kw):
    """The small falling pile: 200 spheres, 10 rows, between the walls, no floor."""
    return lambda: scenes.falling_pile("a", n=PILE_N, bottom=False, relaxed=False, **kw)


def resting(delta=0.01, v_rms=0.05, n=PILE_N, **kw):
    """The same 200 spheres on a floor (the 'dense pile'); ``n`` fewer or more rows."""
    return lambda: scenes.falling_pile("a", n=n, bottom=True, delta=delta, v_rms=v_rms, relaxed=False, **kw)


def _jnp_state(x, v=None, omega=None):
    x = np.asarray(x, float)
    v = np.zeros_like(x) if v is None else np.asarray(v, float)
    omega = np.zeros(len(x)) if omega is None else np.asarray(omega, float)
    return jg.State(x=jnp.asarray(x), v=jnp.asarray(v), omega=jnp.asarray(omega))


def _scene(radius, mass, walls):
    return jg.Scene(radius=jnp.asarray(np.asarray(radius, float)), mass=jnp.asarray(np.asarray(mass, float)),
                    walls=walls, gravity=(0.0, -G), q=0.4)


def heavy_on_top(ratio=1000.0):
    """The resting pile with its top-right sphere ``ratio`` times heavier (same size)."""
    def build():
        scene, params, state = resting(v_rms=0.0)()
        m = np.asarray(scene.mass, float).copy()
        m[-1] *= ratio
        return scene.replace(mass=jnp.asarray(m)), params, state
    return build


def projectile(speed=100.0):
    """The resting pile (at rest) and one more sphere 3 d above it, moving down at ``speed``."""
    def build():
        scene, params, state = resting(v_rms=0.0)()
        x = np.asarray(state.x, float)
        top = x[:, 1].max()
        x = np.vstack([x, [[10.1 * D + 0.3 * D, top + 3 * D]]])
        v = np.vstack([np.zeros((PILE_N, 2)), [[0.0, -speed]]])
        n = PILE_N + 1
        return _scene(np.full(n, R), np.full(n, MASS), scene.walls), params, _jnp_state(x, v)
    return build


def compressed(overlap=0.1):
    """The resting pile's lattice squeezed so that every neighbour pair overlaps by ``overlap`` d."""
    def build():
        scene, params, _ = resting()()
        x = scenes.hex_lattice(PILE_N, 20.2 * D, d=(1 - overlap) * D, delta=0.0)
        x[:, 1] += overlap * D / 2     # the bottom row just touches the floor
        return scene, params, _jnp_state(x)
    return build


def pair_in_a_box(x0, x1):
    """Two spheres at rest in a 10 d wide box with a floor."""
    def build():
        walls = jg.Walls(left=0.0, right=10 * D, bottom=0.0)
        return (_scene([R, R], [MASS, MASS], walls), jg.Params(eps=0.5, mu=0.5, beta0=0.2),
                _jnp_state([x0, x1]))
    return build


def wedged_row(n=10, mu=1.0):
    """``n`` touching spheres in a horizontal row between two walls exactly n d apart, no floor."""
    def build():
        x = np.stack([D / 2 + D * np.arange(n), np.full(n, 0.05)], 1)
        walls = jg.Walls(left=0.0, right=n * D)
        return (_scene(np.full(n, R), np.full(n, MASS), walls),
                jg.Params(eps=0.5, mu=mu, beta0=0.2), _jnp_state(x))
    return build


def zigzag_column(n, width=1.5 * D, gap=0.0, mu_wall=0.0, mu=0.5, eps=0.5):
    """A column one sphere wide (``jaxgran.scenes.zigzag_column``), on a floor."""
    return lambda: scenes.zigzag_column(n, d=D, width_d=width / D, gap_d=gap, eps=eps, mu=mu, mu_wall=mu_wall)


def big_on_small(ratio=10.0):
    """Two rows of small spheres (d) on a floor, a sphere ``ratio`` times larger (mass ratio^3)
    dropped on them from rest, 0.5 d above."""
    def build():
        small = scenes.hex_lattice(39, 20.2 * D, d=D, delta=0.01)
        rb = ratio * R
        big = [[10.1 * D, small[:, 1].max() + R + rb + 0.5 * D]]
        x = np.vstack([small, big])
        radius = np.r_[np.full(len(small), R), rb]
        mass = RHO * 4.0 / 3.0 * math.pi * radius ** 3
        walls = jg.Walls(left=0.0, right=20.2 * D, bottom=0.0)
        return _scene(radius, mass, walls), jg.Params(**scenes.PRESETS["a"]), _jnp_state(x)
    return build


# --- case-specific expectations -------------------------------------------------------------

def _free_fall_drop(res):
    t = res.t()[-1]
    return 0.5 * G * t * t


def com_drop(res):
    c = res.com()
    return c[0, 1] - c[-1, 1]


def expect_free_fall(rtol):
    """Walls that cannot pull (no friction): the centre of mass falls freely."""
    def f(res):
        err = abs(com_drop(res) / _free_fall_drop(res) - 1)
        return err <= rtol, err, f"centre of mass falls freely: |drop / (g t^2/2) - 1| <= {rtol:g}"
    return f


def expect_braked(at_most):
    def f(res):
        ratio = com_drop(res) / _free_fall_drop(res)
        return ratio <= at_most, ratio, f"wall friction brakes the fall: drop / (g t^2/2) <= {at_most:g}"
    return f


def expect_spins_untouched(res):
    w = np.max(np.abs(np.asarray(res.rec["omega"], float)))
    return w == 0.0, w, "spins stay exactly 0 (friction compiled out)"


def expect_spins_excited(at_least):
    def f(res):
        w = np.max(np.abs(np.asarray(res.rec["omega"], float)))
        return w >= at_least, w, f"friction spins spheres up: max |omega| >= {at_least:g} rad/s"
    return f


def expect_comes_to_rest(frac):
    """At the end the kinetic energy is below ``frac`` of E_ref (the pile has settled)."""
    def f(res):
        k = res.kinetic()[-1] / res.e_ref
        return k <= frac, k, f"pile settles: final kinetic energy <= {frac:g} E_ref"
    return f


def expect_stays_put(frac_d):
    def f(res):
        dx = np.max(np.abs(np.asarray(res.final.x, float) - np.asarray(res.state0.x, float))) / D
        return dx <= frac_d, dx, f"stays where it was: max |x - x0| <= {frac_d:g} d"
    return f


def expect_kinetic_gain_below(frac):
    def f(res):
        k = res.kinetic()
        gain = float(np.max(k - k[0]) / res.e_ref)
        return gain <= frac, gain, f"overlap removal gains little kinetic energy: max KE - KE0 <= {frac:g} E_ref"
    return f


def final_overlap(res):
    """The deepest overlap of the final state (pairs and walls), in units of the smallest d."""
    x, w, r = np.asarray(res.final.x, float), res.scene.walls, res.r
    dist = np.linalg.norm(x[:, None] - x[None], axis=-1)
    ov = r[:, None] + r[None] - dist
    np.fill_diagonal(ov, -np.inf)
    worst = ov.max()
    for pos, coord, side in ((w.left, 0, 1), (w.right, 0, -1), (w.bottom, 1, 1), (w.top, 1, -1)):
        if pos is not None:
            worst = max(worst, float(np.max(r - side * (x[:, coord] - pos))))
    return max(float(worst), 0.0) / (2 * r.min())


def expect_final_overlap_below(frac_d):
    def f(res):
        ov = final_overlap(res)
        return ov <= frac_d, ov, f"deepest overlap at the end <= {frac_d:g} d"
    return f


def expect_contained(res):
    """Nothing tunnels through the walls: every centre ends inside the box, above the floor."""
    x, w = np.asarray(res.final.x, float), res.scene.walls
    r = res.r
    slack = x[:, 0] - r - w.left
    slack = np.minimum(slack, w.right - x[:, 0] - r)
    if w.bottom is not None:
        slack = np.minimum(slack, x[:, 1] - r - w.bottom)
    worst = float(-slack.min() / D)
    return worst <= 0.01, worst, "no sphere ends beyond a wall by more than 0.01 d"


def expect_separated(res):
    x = np.asarray(res.final.x, float)
    dist = float(np.linalg.norm(x[0] - x[1]) / D)
    return dist >= 0.99, dist, "coincident centres are pushed apart: distance >= 0.99 d"


def expect_row_falls_straight(res):
    """The row falls freely (no normal load, so no friction) and stays a row."""
    ok, err, _ = expect_free_fall(0.01)(res)
    x = np.asarray(res.final.x, float)
    spread = float(np.ptp(x[:, 1]) / D)
    return ok and spread < 1e-3, max(err, spread), "falls freely and stays straight: |drop/(g t^2/2) - 1| and y-spread/d <= 0.01, 1e-3"


def bottom_force(res, start=-1):
    """Mean force on the floor over the recording intervals from ``start`` on (default: the
    last one), in units of the column's weight."""
    return float(np.mean(ob.floor_load(res.rec, res.scene)[start:]))


def janssen_saturation(res):
    """Janssen's saturation of the zigzag column's floor force, over its weight."""
    w = res.scene.walls.right - res.scene.walls.left
    return scenes.janssen_floor_force(len(res.m), w / D, float(res.params.mu_wall))


def expect_full_weight(rtol):
    def f(res):
        b = bottom_force(res)
        return abs(b - 1) <= rtol, b, f"frictionless walls: floor carries the full weight within {rtol:g}"
    return f


def expect_settled_with_full_weight(rtol, ke_frac):
    """Frictionless walls: the pile is at rest (final kinetic energy <= ``ke_frac`` E_ref)
    and the floor carries its whole weight within ``rtol``, averaged over the recording
    intervals of the run's second half (a settling pile still breathes by ~2 %)."""
    def f(res):
        b = bottom_force(res, start=len(res.rec["wall_impulse"]) // 2)
        k = res.kinetic()[-1] / res.e_ref
        return abs(b - 1) <= rtol and k <= ke_frac, b, (f"settles (final KE <= {ke_frac:g} E_ref) with the full "
                                                       f"weight on the floor within {rtol:g}")
    return f


def expect_janssen(res):
    b, sat = bottom_force(res), janssen_saturation(res)
    return sat * 0.5 <= b <= 1.0 + 0.02, b, (f"wall friction carries weight: Janssen saturation/2 "
                                           f"({sat / 2:.3g}) <= floor force / weight <= 1.02")


def expect_ed_settles(ke_frac):
    """Total energy never rises between records (1e-12 E_ref: round-off), and the final kinetic energy
    (with rotation) is below ``ke_frac`` E_ref = M g d."""
    def f(res):
        rise = float(np.max(np.diff(res.energy())) / res.e_ref)
        k = res.kinetic()[-1] / res.e_ref
        ok = rise <= 1e-12 and k <= ke_frac
        return ok, k, (f"settles: energy only decreases (largest rise {rise:.1g} E_ref <= 1e-12), "
                       f"final kinetic energy <= {ke_frac:g} E_ref")
    return f


def expect_ed_no_overlap(res):
    ov = res.max_overlap()
    return ov <= 1e-9, ov, "ED keeps spheres apart: overlap <= 1e-9 d"


# --- the cases ------------------------------------------------------------------------------

_SMOOTH_WALLS = falling(mu=0.0, mu_wall=0.0)
_SQUEEZED = compressed(0.1)

FALL = 0.02          # 2000 steps of the falling pile at dt = 1e-5 s
REST = 0.02

CASES = {c.name: c for c in [
    # friction extremes on the falling pile
    Case("mu_wall_10", "the pile falls, braked by the walls", falling(mu_wall=10.0), FALL, 2e-4,
         expect=expect_braked(0.99)),
    Case("mu_1", "the pile falls, braked by the walls", falling(mu=1.0), FALL, 2e-4,
         expect=expect_braked(0.99)),
    Case("beta0_-1", "smooth (beta0 = beta0_w = -1): free fall, spins untouched",
         falling(beta0=-1.0, beta0_wall=-1.0), FALL, 2e-4, expect=expect_spins_untouched),
    Case("beta0_0", "beta0 = 0: spins are excited", falling(beta0=0.0, beta0_wall=0.0), FALL, 2e-4,
         expect=expect_spins_excited(1.0)),
    Case("beta0_+1", "beta0 = +1 (perfectly rough): spins are excited",
         falling(beta0=1.0, beta0_wall=1.0), FALL, 2e-4, expect=expect_spins_excited(1.0)),
    Case("mu_0", "mu = mu_w = 0: free fall of the centre of mass",
         _SMOOTH_WALLS, FALL, 2e-4, expect=expect_free_fall(1e-3)),
    Case("mu_0_spins", "mu = mu_w = 0: spins untouched", _SMOOTH_WALLS, FALL, 2e-4,
         expect=expect_spins_untouched),
    # dissipation extremes on the pile on a floor
    Case("eps_0", "perfectly plastic pile settles", resting(eps=0.0, eps_wall=0.0), REST, 2e-4,
         expect=expect_comes_to_rest(1e-4)),
    Case("eps_1", "elastic pile: nothing escapes the box", resting(eps=1.0, eps_wall=1.0), REST, 2e-4,
         expect=expect_contained),
    Case("eps_wall_0", "plastic floor and walls: pile settles", resting(eps_wall=0.0), REST, 2e-4,
         expect=expect_comes_to_rest(1e-3)),
    # jams
    Case("lattice_delta_0", "touching lattice filling a 20 d box stays at rest",
         resting(delta=0.0, v_rms=0.0, width_d=20.0), REST, 2e-4, expect=expect_stays_put(1e-3)),
    Case("wedged_row", "exact-fit row: no normal load, so no friction: free fall, stays straight",
         wedged_row(), 0.02, 2e-4, expect=expect_row_falls_straight),
    Case("column_mu_wall_0", "column, frictionless walls: floor carries the full weight",
         zigzag_column(100, gap=0.0, mu_wall=0.0), 0.05, 1e-3, record=("states", "wall_impulse"),
         expect=expect_full_weight(0.02)),
    Case("column_mu_wall_0.5", "column, mu_w = 0.5: floor force between Janssen's saturation/2 and the weight",
         zigzag_column(100, gap=0.0, mu_wall=0.5), 0.05, 1e-3, record=("states", "wall_impulse"),
         expect=expect_janssen),
    # violent events
    Case("projectile_100_dt_1e-6", "100 m/s into the resting pile (dt = 1e-6 s): nothing leaves the box",
         projectile(100.0), 5e-4, 1e-5, solver=jg.Solver(dt=1e-6, sweeps=20), overlap_tol=0.25,
         expect=expect_contained),
    Case("projectile_100", "100 m/s into the resting pile at dt = 1e-5 s: runs, nothing leaves the box",
         projectile(100.0), 5e-3, 1e-4, overlap_tol=0.25, expect=expect_contained),
    Case("coarse_dt", "dt = 1e-3 s for 0.03 s: braked fall, no blow-up", falling(), 0.03, 1e-3,
         solver=jg.Solver(dt=1e-3, sweeps=20), overlap_tol=0.2, expect=expect_braked(1.0)),
    Case("coarse_dt_long", "dt = 1e-3 s for 0.1 s: braked fall, no blow-up", falling(), 0.1, 1e-3,
         solver=jg.Solver(dt=1e-3, sweeps=20), overlap_tol=0.2, expect=expect_braked(1.0)),
    Case("fine_dt", "dt = 1e-7 s (2000 steps): braked fall", falling(), 2e-4, 1e-5,
         solver=jg.Solver(dt=1e-7, sweeps=20), expect=expect_braked(1.0)),
    # bad geometry
    Case("overlap_10pct", "10 % overlaps resolved; kinetic energy gained stays small",
         _SQUEEZED, 0.02, 2e-4, overlap_tol=0.25, energy_tol=1.0,
         expect=expect_kinetic_gain_below(0.2)),
    Case("overlap_10pct_gone", "10 % overlaps are gone at the end", _SQUEEZED, 0.02, 2e-4,
         overlap_tol=0.25, energy_tol=1.0, expect=expect_final_overlap_below(0.01)),
    Case("overlap_10pct_no_growth", "10 % overlaps never grow during their removal",
         _SQUEEZED, 0.02, 2e-4, overlap_tol=0.1 + 1e-6, energy_tol=1.0),
    Case("touching_wall", "sphere exactly touching floor and wall stays put",
         pair_in_a_box([R, R], [5 * D, R]), 0.02, 1e-3, expect=expect_stays_put(1e-3)),
    Case("coincident", "coincident centres: defined normal, pushed apart, no NaN",
         pair_in_a_box([5 * D, R], [5 * D, R]), 0.02, 1e-3, overlap_tol=1.0 + 1e-6, energy_tol=1.0,
         expect=expect_separated),
    # size and mass disparity
    # 32 colours: the landing needs more than the 16 sized from the start, and a regrowth
    # would compile the run again
    Case("radius_1_10", "a sphere 10x larger (1000x heavier) lands on small ones and is held",
         big_on_small(10.0), 0.03, 1e-3, solver=CD.replace(max_colors=32), overlap_tol=0.05,
         expect=expect_contained),
    Case("mass_1_1000", "a 1000x heavier sphere on top of the resting pile is held",
         heavy_on_top(1000.0), REST, 2e-4, overlap_tol=0.05, expect=expect_contained),
    # tall piles need the accelerated sweeps: plain ones spread the weight like diffusion
    # (O(H^2) sweeps for H layers) and a 1000-high column sinks into overlap (slow job)
    Case("column_1000", "1000-high column, accelerated sweeps: floor carries the full weight",
         zigzag_column(1000, gap=0.0, mu_wall=0.0), 0.03, 1e-2, solver=TALL,
         record=("states", "wall_impulse"), expect=expect_settled_with_full_weight(0.02, 1e-4)),
    # the 1000-layer column: 1000 rows of 20/19 touching spheres filling a 20 d box,
    # frictionless walls (slow job only)
    Case("column_wide_slow", "1000-layer, 19,500-sphere pile, accelerated sweeps: floor carries the full weight",
         lambda: scenes.falling_pile("a", n=19500, bottom=True, delta=0.0, v_rms=0.0, width_d=20.0,
                                     mu_wall=0.0, relaxed=False),
         0.0075, 2.5e-3, solver=TALL, record=("states", "wall_impulse"),
         expect=expect_settled_with_full_weight(0.02, 1e-4)),
    # the event-driven engine (float64 always, numba)
    Case("ed_dense_pile", "ED with the TC model on the resting pile: no overlap",
         resting(), 0.02, 1e-3, engine="ed", expect=expect_ed_no_overlap),
    Case("ed_falling_pile", "ED with the TC model on the falling pile: no overlap",
         falling(), 0.02, 1e-3, engine="ed", expect=expect_ed_no_overlap),
    # settling onto a floor: energy only decreases, the pile comes to rest (TC micro-collisions of ~1e-7 s
    # go on in it: its bottom spheres are kept rattling, so they do not rest on the floor), no overlap
    Case("ed_pile_settles", "ED: 98 spheres dropped through 0.01 d gaps onto a floor settle (TC model)",
         resting(v_rms=0.0, n=100), 0.02, 1e-3, engine="ed", overlap_tol=1e-9, energy_tol=1e-12,
         expect=expect_ed_settles(1e-5)),
    Case("ed_dense_pile_settles_slow", "ED: the 200-sphere dense pile (v_rms 0.05 m/s) settles on its floor",
         resting(), 0.05, 1e-3, engine="ed", overlap_tol=1e-9, energy_tol=1e-12,
         expect=expect_ed_settles(1e-5)),
]}

# cases that run only in the slow job (minutes each, or known to end in an error after minutes)
SLOW = ("projectile_100", "coarse_dt_long", "column_1000", "column_wide_slow", "ed_dense_pile_settles_slow")
# cases the engine runs in float64 only
FLOAT64_ONLY = tuple(name for name, c in CASES.items() if c.engine == "ed")
