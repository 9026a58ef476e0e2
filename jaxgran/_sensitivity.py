"""Gradients of a loss over a whole CD run: ``sensitivity`` and its finite-difference
``sensitivity.check``.

The run is a pure program: the steps in nested scans (segments of steps inside a
recording interval, intervals inside chunks, chunks), every level rematerialised in the
backward pass (``jax.checkpoint`` with the caller's policy), so that gradient memory
grows like the square root of the number of steps rather than linearly.  What a gradient
means -- the time-of-impact sensitivity of the hard-sphere flow on this realisation --
is ``docs/sensitivity.md``'s subject.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _run
from ._active import dense_if_transformed
from ._contacts import OVERFLOW_DOMAIN, ContactCache, describe_overflow
from ._native import kernel_for
from ._rollout import rollout
from ._simulate import ContactOverflowError
from ._step import allocate_members, friction_on, init_contacts
from ._types import Params, Scene, Solver, State
from ._validate import PARAM_RANGES, check

__all__ = ["sensitivity", "check_gradients", "GradientCheck", "GradientReport", "PARAM_NAMES", "STATE_NAMES", "Problem", "prepare"]

PARAM_NAMES = tuple(f.name for f in dataclasses.fields(Params))
STATE_NAMES = ("x0", "v0")
_FRICTION = {"mu", "mu_wall", "beta0", "beta0_wall"}


# ---------------------------------------------------------------------- the pure run

@dataclasses.dataclass(frozen=True)
class _Plan:
    """Static shape of a run: K intervals of ``seg * m`` steps, in ``outer`` chunks of ``c``."""
    loss: Any
    solver: Solver
    record: tuple
    seg: int
    m: int
    c: int
    outer: int
    edges: tuple
    remat: bool
    policy: Any
    batched: bool


def _near_sqrt_divisor(n: int, small: int = 16) -> int:
    """The divisor of n nearest sqrt(n) (n itself when n <= ``small``: not worth a level)."""
    if n <= small:
        return n
    root = math.sqrt(n)
    divs = [d for d in range(1, int(root) + 2) if n % d == 0]
    divs += [n // d for d in divs]
    return min(divs, key=lambda d: (abs(d - root), d))


def _reduce_worst(w):
    ax = tuple(range(w["overflow"].ndim))
    return {"overflow": jax.lax.reduce(w["overflow"], jnp.zeros((), jnp.int32), jax.lax.bitwise_or, ax),
            "max_overlap": jnp.max(w["max_overlap"]), "max_residual": jnp.max(w["max_residual"])}


def _records(plan: _Plan, scene, params, state):
    """(records, worst) of one member's run: the records dict the loss takes."""
    bins_rec = tuple(r for r in plan.record if r != "states")
    remat = (lambda f: jax.checkpoint(f, policy=plan.policy)) if plan.remat else (lambda f: f)

    def segment(p, st):
        st, rec, info = rollout(scene, p, st, plan.solver, plan.seg, record=bins_rec, every=plan.seg,
                                checkpoint=False)
        worst = {"overflow": info["overflow"], "max_overlap": info["max_overlap"], "max_residual": info["residual"]}
        return st, ({k: a[0] for k, a in rec.items()}, worst)

    def interval(p, st):
        if plan.m == 1:
            st, (bins, worst) = segment(p, st)
        else:
            seg = remat(segment)
            st, (b, w) = jax.lax.scan(lambda s, _: seg(p, s), st, None, length=plan.m)
            bins, worst = {k: jnp.sum(a, axis=0) for k, a in b.items()}, _reduce_worst(w)
        out = dict(bins)
        if "states" in plan.record:
            out.update(x=st.x, v=st.v, omega=st.omega)
        return st, (out, worst)

    def chunk(p, st):
        f = remat(interval)
        return jax.lax.scan(lambda s, _: f(p, s), st, None, length=plan.c)

    # levels of length 1 are left out: each level is one more copy of the step to compile
    if plan.c * plan.outer == 1:
        _, (rec, worst) = interval(params, state)
        rec = {k: a[None] for k, a in rec.items()}
    elif plan.outer == 1 or plan.c == 1:
        f = remat(interval)
        _, (rec, worst) = jax.lax.scan(lambda s, _: f(params, s), state, None, length=plan.c * plan.outer)
        worst = _reduce_worst(worst)
    else:
        g = remat(chunk)
        _, (rec, worst) = jax.lax.scan(lambda s, _: g(params, s), state, None, length=plan.outer)
        flat = lambda a: a.reshape((plan.outer * plan.c,) + a.shape[2:])
        rec = {k: flat(a) for k, a in rec.items()}
        worst = _reduce_worst(worst)
    edges = np.asarray(plan.edges, np.float64)
    out = {"t_bins": edges}
    if "states" in plan.record:
        out["t"] = edges.copy()
        for name, a0 in (("x", state.x), ("v", state.v), ("omega", state.omega)):
            out[name] = jnp.concatenate([a0[None], rec[name]])
    for k in bins_rec:
        out[k] = rec[k]
    out["info"] = {"max_overlap": worst["max_overlap"], "max_residual": worst["max_residual"]}
    return out, worst


def _member(plan, theta, scene, params, state):
    p = params.replace(**{k: v for k, v in theta.items() if k in PARAM_NAMES})
    st = state
    if "x0" in theta:
        st = st.replace(x=theta["x0"])
    if "v0" in theta:
        st = st.replace(v=theta["v0"])
    rec, worst = _records(plan, scene, p, st)
    return plan.loss(rec), worst


def _objective(plan, theta, scene, params, state):
    """(value, worst): the loss, averaged over the members of a batched state."""
    if not plan.batched:
        val, worst = _member(plan, theta, scene, params, state)
        return jnp.asarray(val).reshape(()), worst
    shared = {k: v for k, v in theta.items() if k in PARAM_NAMES}
    own = {k: v for k, v in theta.items() if k not in PARAM_NAMES}
    vals, worst = jax.vmap(lambda o, s: _member(plan, {**shared, **o}, scene, params, s))(own, state)
    return jnp.mean(vals), _reduce_worst(worst)


@functools.partial(jax.jit, static_argnums=0)
def _reverse(plan, theta, scene, params, state):
    (val, worst), g = jax.value_and_grad(lambda th: _objective(plan, th, scene, params, state), has_aux=True)(theta)
    return val, g, worst


@functools.partial(jax.jit, static_argnums=0)
def _forward(plan, theta, scene, params, state):
    def f(th):
        val, worst = _objective(plan, th, scene, params, state)
        return val, (val, worst)
    g, (val, worst) = jax.jacfwd(f, has_aux=True)(theta)
    return val, g, worst


@functools.partial(jax.jit, static_argnums=0)
def _value(plan, theta, scene, params, state):
    return _objective(plan, theta, scene, params, state)


# ---------------------------------------------------------------------- inputs

def _check_wrt(wrt, allow_state=True) -> tuple:
    wrt = _run.name_tuple(wrt, "wrt")
    known = PARAM_NAMES + (STATE_NAMES if allow_state else ())
    bad = [w for w in wrt if not isinstance(w, str) or w not in known]
    if bad:
        raise ValueError(f"wrt names {bad} are not differentiable inputs; choose from {known}")
    if not wrt:
        raise ValueError("wrt is empty: name at least one of " + ", ".join(known))
    if len(set(wrt)) != len(wrt):
        raise ValueError(f"wrt names {wrt} repeat a name")
    return wrt


def _check_policy(checkpoint):
    if checkpoint is True or checkpoint is None:
        return True, jax.checkpoint_policies.nothing_saveable
    if checkpoint is False:
        return False, None
    if callable(checkpoint):
        return True, checkpoint
    raise TypeError(f"checkpoint must be True, False or a jax.checkpoint_policies policy, got {checkpoint!r}")


def _stack_members(states):
    if not states:
        raise ValueError("an ensemble needs at least one state")
    bad = [k for k, s in enumerate(states) if not isinstance(s, State)]
    if bad:
        raise TypeError(f"ensemble members {bad} are not jaxgran.State")
    ts = {float(np.asarray(s.t)) for s in states}
    if len(ts) > 1:
        raise ValueError(f"ensemble members start at different times {sorted(ts)} s; they share one time grid")
    shapes = {np.shape(s.x) for s in states}
    if len(shapes) > 1:
        raise ValueError(f"ensemble members have different shapes {sorted(shapes)}")
    stack = lambda name: jnp.stack([jnp.asarray(getattr(s, name)) for s in states])
    return State(x=stack("x"), v=stack("v"), omega=stack("omega"), t=ts.pop())


@dataclasses.dataclass
class Problem:
    """A prepared problem: what ``sensitivity``, ``check_gradients`` and ``fit`` run."""
    plan: _Plan
    scene: Scene
    params: Params
    state: State
    theta: dict
    wrt: tuple
    mode: str
    n_members: int

    def evaluate(self, theta=None, grad: bool = True, max_regrow: int = 4):
        """(value, grads or None, worst) at ``theta`` (default: the inputs), regrowing the
        contact buffers after an overflow (and keeping the grown buffers)."""
        theta = self.theta if theta is None else theta
        state = self.state
        for _ in range(max_regrow + 1):
            if grad:
                val, g, worst = (_reverse if self.mode == "reverse" else _forward)(
                    self.plan, theta, self.scene, self.params, state)
            else:
                (val, worst), g = _value(self.plan, theta, self.scene, self.params, state), None
            bits = int(worst["overflow"])
            if not bits:
                self.state = state
                if g is not None:
                    _check_finite(val, g, self.plan, state)
                return val, g, worst
            if bits & OVERFLOW_DOMAIN:
                break
            state = state.replace(contacts=allocate_members(self.scene, state, self.plan.solver, bits))
        raise ContactOverflowError(f"contact buffers overflowed ({describe_overflow(bits)}); set Solver."
                                   "max_neighbors/max_per_cell/max_colors larger, or reduce dt")


def _check_finite(val, g, plan, state):
    """FloatingPointError when the gradient is not finite although the value is."""
    bad = [k for k, v in g.items() if not np.all(np.isfinite(np.asarray(v)))]
    if not bad or not np.isfinite(float(val)):
        return
    steps = int(round((plan.edges[-1] - plan.edges[0]) / plan.solver.dt))
    raise FloatingPointError(
        f"the gradient with respect to {', '.join(bad)} is not finite although the loss is ({float(val)!r}): "
        f"the backward pass over {steps} steps in {jnp.asarray(state.x).dtype} overflowed (a chaotic flow's "
        "sensitivities grow with the horizon; docs/sensitivity.md, 'When a gradient is NaN'). A shorter t_end, "
        "more sweeps, or float64 (jax.config.update('jax_enable_x64', True) before building the scene) gives "
        "a finite gradient")


def prepare(loss, scene, params, state, solver, t_end, *, wrt, ensemble=None, mode="reverse", every=None,
            checkpoint=True, record=None, allow_state=True) -> Problem:
    """Check the inputs of ``sensitivity`` and build its ``Problem`` (see there)."""
    if not callable(loss):
        raise TypeError(f"loss must be a callable records -> scalar, got {loss!r}")
    if not isinstance(params, Params):
        raise TypeError(f"params must be jaxgran.Params, got {type(params).__name__}")
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be jaxgran.Scene, got {type(scene).__name__}")
    if not isinstance(solver, Solver):
        raise TypeError(f"solver must be jaxgran.Solver, got {type(solver).__name__}")
    wrt = _check_wrt(wrt, allow_state)
    if mode not in ("reverse", "forward"):
        raise ValueError(f"mode must be 'reverse' or 'forward', got {mode!r}")
    if mode == "reverse" and solver.tol > 0 and kernel_for(solver) != "numba":
        raise ValueError(f"Solver.tol = {solver.tol!r} > 0 stops the vectorised sweeps (kernel "
                         f"{kernel_for(solver)!r}) in a while_loop, which reverse-mode gradients cannot pass: the "
                         "gradient needs Solver(tol=0) (a fixed sweep count), kernel='numba' or mode='forward'")
    remat, policy = _check_policy(checkpoint)
    if record is None:
        record = getattr(loss, "record", ("states",))
    record = _run.normalise_record(record, lacks=_run.CD_LACKS, engine="jaxgran.sensitivity")

    if isinstance(state, (list, tuple)):
        state = _stack_members(list(state))
    if not isinstance(state, State):
        raise TypeError(f"state must be a jaxgran.State, a stacked State or a list of them, "
                        f"got {type(state).__name__}")
    batched = np.ndim(state.x) == 3
    n_members = int(np.shape(state.x)[0]) if batched else 1
    if ensemble is not None:
        if isinstance(ensemble, bool) or not isinstance(ensemble, (int, np.integer)) or ensemble < 1:
            raise ValueError(f"ensemble must be an int K >= 1 (the number of member states), got {ensemble!r}")
        if int(ensemble) != n_members:
            raise ValueError(f"ensemble = {ensemble} but state holds {n_members} member(s): pass K states, "
                             "e.g. [jaxgran.scenes.falling_pile(seed=s)[2] for s in range(K)], or a stacked State")
    t0 = float(np.asarray(state.t).reshape(-1)[0])
    if batched and np.ndim(state.t) and not np.all(np.asarray(state.t) == t0):
        raise ValueError("the members of a batched state must share one start time")
    grid = _run.time_grid(t0, t_end, every, dt=solver.dt)
    if grid.n_intervals < 1:
        raise ValueError(f"t_end = {t_end!r} s leaves no step after t = {t0!r} s")

    friction = bool(_FRICTION & set(wrt)) or friction_on(solver, params)
    solver = solver.replace(friction=friction)
    if batched or mode == "reverse":
        solver = dense_if_transformed(solver)
    if batched:
        if not isinstance(state.contacts, ContactCache):
            state = init_contacts(scene, state.replace(t=t0), solver)
        state = state.replace(t=jnp.full((n_members,), t0, jnp.asarray(state.x).dtype))
    else:
        check(scene, params, state.replace(contacts=None), solver)
        if not isinstance(state.contacts, ContactCache):
            state = init_contacts(scene, state, solver)
    dtype = jnp.asarray(state.x).dtype
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), params)
    if not batched:
        state = state.replace(t=jnp.asarray(t0, dtype))
    theta = {}
    for name in wrt:
        theta[name] = (jnp.asarray(state.x) if name == "x0" else jnp.asarray(state.v) if name == "v0"
                       else getattr(params, name))
    seg = _near_sqrt_divisor(grid.per_interval)
    c = _near_sqrt_divisor(grid.n_intervals, small=3)
    plan = _Plan(loss=loss, solver=solver, record=record, seg=seg, m=grid.per_interval // seg, c=c,
                 outer=grid.n_intervals // c, edges=tuple(float(e) for e in grid.edges()), remat=remat,
                 policy=policy, batched=batched)
    return Problem(plan, scene, params, state, theta, wrt, mode, n_members)


def _out(g):
    return {k: (float(v) if np.ndim(v) == 0 else np.asarray(v)) for k, v in g.items()}


# ---------------------------------------------------------------------- public API

def sensitivity(loss, scene: Scene, params: Params, state, solver: Solver, t_end: float, *,
                wrt=("mu_wall", "eps"), ensemble: int | None = None, mode: str = "reverse",
                every: float | None = None, checkpoint=True, record=None):
    """The value of ``loss`` on a CD run from ``state`` to ``t_end`` and its gradient:
    ``(value, grads)``.

    Args:
      loss: a function of the run's records (the dict ``simulate`` returns, traced
        entries as JAX arrays, ``t``/``t_bins`` NumPy; see ``jaxgran.losses``) to a scalar.
      scene, params, solver: as for ``simulate``; ``solver.tol`` must be 0 for
        ``mode="reverse"`` (a fixed sweep count: the adaptive sweeps are a ``while_loop``,
        which reverse mode cannot differentiate).
      state: one ``State``, a list of them, or a stacked ``State`` (x (K, N, 2)) -- an
        ensemble: the loss and its gradient are averaged over the members by ``vmap``
        (a chaotic flow's single trajectory gives a noisy gradient).
      t_end: end time, s; ``every``: recording interval, s (a multiple of ``solver.dt``;
        None: one interval).  The loss sees states at t0 and every ``every`` s.
      wrt: names to differentiate: ``Params`` fields (``"eps"``, ``"mu"``, ``"beta0"``,
        ``"eps_wall"``, ``"mu_wall"``, ``"beta0_wall"``; each its own leaf: the wall
        values are not tied to the particle ones) and ``"x0"``/``"v0"`` (the initial
        positions (N, 2) m and velocities (N, 2) m/s; (K, N, 2) for an ensemble).
      ensemble: K, the number of members expected in ``state`` (a check), or None.
      mode: "reverse" (``jax.grad``, any number of parameters) or "forward"
        (``jax.jacfwd``: one forward-mode pass per scalar, for few parameters; with the
        compiled sweeps on CPU, one parameter costs 2.6-3.1x the forward run against
        reverse mode's 3.9-4.0x, two on two cores 3.3-3.6x against 3.8-3.9x, and nothing
        is stored per step: docs/sensitivity.md).
      checkpoint: True (rematerialise every level: ``jax.checkpoint_policies.nothing_saveable``),
        a ``jax.checkpoint_policies`` policy, or False (no rematerialisation: memory
        linear in the steps).
      record: the records to compute; None: ``loss.record`` (``jaxgran.losses``) or "states".

    Returns ``(value, grads)``: value a float (units of the loss), grads a dict keyed like
    ``wrt`` -- floats for parameters, NumPy arrays for ``x0``/``v0``.  A contact buffer
    that overflows is enlarged and the run redone.  Same shapes, solver, loss object
    and plan reuse one compiled program.  ``sensitivity.check`` compares the gradient
    with finite differences.
    """
    prob = prepare(loss, scene, params, state, solver, t_end, wrt=wrt, ensemble=ensemble, mode=mode, every=every,
                   checkpoint=checkpoint, record=record)
    val, g, _ = prob.evaluate()
    return float(val), _out(g)


@dataclasses.dataclass(frozen=True)
class GradientCheck:
    """One input's check: the gradient (along ``direction`` for an array), the central
    differences at steps h and h/2, their relative difference, and the verdict."""
    name: str
    grad: float
    fd: float
    fd_half: float
    h: float
    rel_error: float
    fd_converged: bool
    ok: bool


class GradientReport(tuple):
    """A tuple of ``GradientCheck``; ``ok`` when all agree; ``str()`` is a table."""

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self)

    @property
    def disagree(self) -> list:
        return [c.name for c in self if not c.ok]

    def __getitem__(self, key):
        if isinstance(key, str):
            for c in self:
                if c.name == key:
                    return c
            raise KeyError(key)
        return tuple.__getitem__(self, key)

    def __str__(self):
        rows = [f"{'input':<12}{'gradient':>14}{'central FD':>14}{'FD (h/2)':>14}{'rel err':>10}  verdict"]
        for c in self:
            verdict = "agree" if c.ok else ("DISAGREE (FD not converged: an event is near)" if not c.fd_converged
                                           else "DISAGREE")
            rows.append(f"{c.name:<12}{c.grad:>14.6g}{c.fd:>14.6g}{c.fd_half:>14.6g}{c.rel_error:>10.2g}  {verdict}")
        return "\n".join(rows)


def check_gradients(loss, scene: Scene, params: Params, state, solver: Solver, t_end: float, *,
                    wrt=("mu_wall", "eps"), h: float = 1e-3, rtol: float = 0.05, atol: float = 0.0,
                    seed: int = 0, **kw) -> GradientReport:
    """Compare ``sensitivity``'s gradient with central finite differences on the same
    realisation (same initial state, same solver): a ``GradientReport``.

    For a parameter p the difference is (L(p + h) - L(p - h)) / 2h with h = ``h``
    max(|p|, 0.1) (shifted inside the parameter's range at a bound); for ``x0``/``v0``
    the directional derivative along a random unit direction (``seed``), h = ``h`` times
    the mean radius (x0) or the rms speed (v0).  An input agrees when
    |grad - fd| <= rtol |fd| + atol.  The differences are also taken at h/2: when the two
    disagree by more than ``rtol`` the loss is not smooth within h (an event -- an impact,
    a stick-slip switch, a neighbour-list rebuild -- lies inside the bracket) and the
    report says so.  Other keywords as for ``sensitivity``.
    """
    prob = prepare(loss, scene, params, state, solver, t_end, wrt=wrt, **kw)
    _, g, _ = prob.evaluate()
    value = lambda th: float(prob.evaluate(th, grad=False)[0])
    rng = np.random.default_rng(seed)
    checks = []
    for name in prob.wrt:
        p0 = prob.theta[name]
        if name in PARAM_NAMES:
            lo, hi = PARAM_RANGES[name]
            step = h * max(abs(float(p0)), 0.1)
            centre = min(max(float(p0), lo + step), hi - step)
            direction, grad = None, float(g[name])
            if centre != float(p0):
                raise ValueError(f"{name} = {float(p0)!r} is within h of its bound [{lo}, {hi}]: choose a smaller h")
            at = lambda s: {**prob.theta, name: jnp.asarray(centre + s, p0.dtype)}
        else:
            direction = rng.standard_normal(np.shape(p0))
            direction /= np.linalg.norm(direction)
            scale = (float(np.mean(np.asarray(scene.radius))) if name == "x0"
                     else max(float(np.sqrt(np.mean(np.asarray(p0) ** 2))), 1e-3))
            step = h * scale
            grad = float(np.sum(np.asarray(g[name]) * direction))
            d = jnp.asarray(direction, p0.dtype)
            at = lambda s: {**prob.theta, name: p0 + s * d}
        fd = (value(at(step)) - value(at(-step))) / (2 * step)
        fd2 = (value(at(step / 2)) - value(at(-step / 2))) / step
        converged = abs(fd - fd2) <= rtol * max(abs(fd), abs(fd2)) + atol
        rel = abs(grad - fd) / max(abs(fd), 1e-300)
        checks.append(GradientCheck(name, grad, fd, fd2, step, rel, converged,
                                    abs(grad - fd) <= rtol * abs(fd) + atol))
    return GradientReport(checks)


sensitivity.check = check_gradients
