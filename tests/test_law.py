"""The impulse law against an independent implementation of the paper's eqs. (1)-(3)."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxgran
from jaxgran._law import contact_impulse, inv_masses

# the loops below call these hundreds of times: compiled once, not dispatched op by op
# (the op-by-op path is what test_separating_pair_... and the gradient test call)
collision = jax.jit(jaxgran.collision)
contact_impulse_jit = jax.jit(contact_impulse)


def paper_collision(n, v1, w1, v2, w2, r1, r2, m1, m2, eps, mu, beta0):
    """Eqs. (1)-(3) written out in 3D vectors, for solid spheres (2/7, 7/2)."""
    n3 = np.array([n[0], n[1], 0.0])
    z = np.array([0.0, 0.0, 1.0])
    v1, v2 = np.append(v1, 0.0), np.append(v2, 0.0)
    vc = v1 - v2 - np.cross(r1 * w1 * z + r2 * w2 * z, n3)               # eq. (2)
    vcn = (vc @ n3) * n3
    vct = vc - vcn
    if vc @ n3 >= 0:
        return v1[:2], w1, v2[:2], w2
    m12 = m1 if np.isinf(m2) else m1 * m2 / (m1 + m2)
    cos_g = (vc @ n3) / np.linalg.norm(vc)
    sin_g = np.linalg.norm(vct) / np.linalg.norm(vc)
    beta1 = -1 - 3.5 * mu * (1 + eps) * cos_g / sin_g if sin_g > 0 else np.inf
    beta = min(beta0, beta1)                                                 # eq. (3)
    dP = -m12 * (1 + eps) * vcn - (2 / 7) * m12 * (1 + beta) * vct           # eq. (1)
    I1 = 0.4 * m1 * r1 ** 2
    w1n = w1 + np.cross(-r1 * n3, dP)[2] / I1
    if np.isinf(m2):
        return (v1 + dP / m1)[:2], w1n, v2[:2], w2
    I2 = 0.4 * m2 * r2 ** 2
    w2n = w2 + np.cross(r2 * n3, -dP)[2] / I2
    return (v1 + dP / m1)[:2], w1n, (v2 - dP / m2)[:2], w2n


def random_cases(rng, k):
    for i in range(k):
        phi = rng.uniform(0, 2 * np.pi)
        n = np.array([np.cos(phi), np.sin(phi)])
        r1, r2 = rng.uniform(0.1e-3, 1e-3, 2)
        m1, m2 = rng.uniform(1e-6, 1e-3, 2)
        if i % 5 == 0:
            m2 = np.inf
        eps = [0.0, 1.0, rng.uniform()][i % 3]
        beta0 = [-1.0, 1.0, rng.uniform(-1, 1), 0.2][i % 4]
        mu = [0.0, 0.05, 0.5, 10.0][i % 4]
        v1, v2 = rng.normal(0, 1, 2), rng.normal(0, 1, 2)
        w1, w2 = rng.normal(0, 2000, 2)
        if np.isinf(m2):  # a wall does not move
            v2, w2 = np.zeros(2), 0.0
        if i % 2:  # make sure most cases approach
            v1 = v1 - 2 * abs(v1 @ n) * n
        yield n, v1, w1, v2, w2, r1, r2, m1, m2, eps, mu, beta0


def test_collision_matches_independent_eqs_1_to_3_in_both_regimes(x64):
    rng = np.random.default_rng(1)
    regimes = set()
    for case in random_cases(rng, 400):
        n, v1, w1, v2, w2, r1, r2, m1, m2, eps, mu, beta0 = case
        got = collision(jnp.array(n), jnp.array(v1), w1, jnp.array(v2), w2, r1, r2, m1, m2,
                        eps, mu, beta0)
        ref = paper_collision(*case)
        for g, r in zip(got, ref):
            scale = max(np.max(np.abs(r)), 1e-30)
            assert np.max(np.abs(np.asarray(g) - r)) <= 1e-12 * scale
        # which branch of beta = min(beta0, beta1) was taken
        t = np.array([-n[1], n[0]])
        un, ut = (v1 - v2) @ n, (v1 - v2) @ t - (r1 * w1 + r2 * w2)
        if un < 0 and ut != 0:
            beta1 = -1 + 3.5 * mu * (1 + eps) * abs(un) / abs(ut)
            regimes.add("stick" if beta0 <= beta1 else "slide")
    assert regimes == {"stick", "slide"}


def test_collision_conserves_momentum_and_angular_momentum(x64):
    rng = np.random.default_rng(2)
    for case in random_cases(rng, 200):
        n, v1, w1, v2, w2, r1, r2, m1, m2, eps, mu, beta0 = case
        if np.isinf(m2):
            continue
        x1, x2 = np.zeros(2), -(r1 + r2) * n            # touching, n from 2 to 1
        a1, b1, a2, b2 = (np.asarray(o) for o in collision(
            jnp.array(n), jnp.array(v1), w1, jnp.array(v2), w2, r1, r2, m1, m2, eps, mu, beta0))
        p0, p1 = m1 * v1 + m2 * v2, m1 * a1 + m2 * a2
        np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-13 * np.abs(p0).max() + 1e-18)
        cross = lambda x, v: x[0] * v[1] - x[1] * v[0]
        L = lambda va, wa, vb, wb: (m1 * cross(x1, va) + m2 * cross(x2, vb)
                                    + 0.4 * m1 * r1 ** 2 * wa + 0.4 * m2 * r2 ** 2 * wb)
        L0 = L(v1, w1, v2, w2)
        assert abs(L(a1, b1, a2, b2) - L0) <= 1e-12 * (abs(L0) + m1 * r1 * np.abs(v1).max())


def test_collision_never_increases_energy(x64):
    rng = np.random.default_rng(3)
    for case in random_cases(rng, 300):
        n, v1, w1, v2, w2, r1, r2, m1, m2, eps, mu, beta0 = case
        a1, b1, a2, b2 = (np.asarray(o) for o in collision(
            jnp.array(n), jnp.array(v1), w1, jnp.array(v2), w2, r1, r2, m1, m2, eps, mu, beta0))
        E = lambda va, wa, vb, wb: (0.5 * m1 * va @ va + 0.2 * m1 * r1 ** 2 * wa ** 2
                                    + (0 if np.isinf(m2) else 0.5 * m2 * vb @ vb + 0.2 * m2 * r2 ** 2 * wb ** 2))
        E0 = E(v1, w1, v2, w2)
        assert E(a1, b1, a2, b2) <= E0 * (1 + 1e-12)


def test_separating_pair_is_returned_unchanged():
    n = jnp.array([1.0, 0.0])
    out = jaxgran.collision(n, jnp.array([1.0, 0.2]), 3.0, jnp.array([-1.0, 0.0]), -2.0,
                            5e-4, 5e-4, 1e-3, 1e-3, 0.5, 0.5, 0.2)
    for a, b in zip(out, (jnp.array([1.0, 0.2]), 3.0, jnp.array([-1.0, 0.0]), -2.0)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_wall_collision_has_no_nan_in_value_or_gradient():
    def f(v1, mu):
        out = jaxgran.collision(jnp.array([0.0, 1.0]), v1, 10.0, jnp.zeros(2), 0.0,
                                5e-4, 5e-4, 1e-3, jnp.inf, 0.9, mu, 0.2)
        return jnp.sum(out[0]) + out[1] + jnp.sum(out[2]) + out[3]

    val, grads = jax.value_and_grad(f, argnums=(0, 1))(jnp.array([0.3, -1.0]), 0.5)
    assert np.isfinite(val)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    # a head-on impact (zero tangential velocity) is the 0/0 point of beta1
    val, grads = jax.value_and_grad(f, argnums=(0, 1))(jnp.array([0.0, -1.0]), 0.5)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in (val,) + tuple(grads))


def test_collision_vmaps_over_a_batch_of_cases(x64):
    rng = np.random.default_rng(4)
    cases = list(random_cases(rng, 16))
    cols = [jnp.array(np.array([c[k] for c in cases])) for k in range(12)]
    batched = jax.jit(jax.vmap(jaxgran.collision))(*cols)
    for j, case in enumerate(cases):
        one = collision(*(jnp.array(c) for c in case))
        for b, o in zip(batched, one):
            np.testing.assert_allclose(np.asarray(b)[j], np.asarray(o), rtol=1e-14, atol=1e-300)


def test_contact_impulse_of_one_contact_equals_collision(x64):
    rng = np.random.default_rng(5)
    for case in random_cases(rng, 200):
        n, v1, w1, v2, w2, r1, r2, m1, m2, eps, mu, beta0 = case
        t = np.array([-n[1], n[0]])
        un = (v1 - v2) @ n
        if un >= 0:
            continue
        ut = (v1 - v2) @ t - (r1 * w1 + r2 * w2)
        wn, wt = inv_masses(m1, m2, 0.4)
        pn, pt = contact_impulse_jit(un, ut, 0.0, 0.0, -eps * un, -beta0 * ut, wn, wt, mu)
        ref = paper_collision(*case)
        dP = np.asarray(pn) * n + np.asarray(pt) * t
        np.testing.assert_allclose((v1 + dP / m1), ref[0], rtol=1e-12, atol=1e-12 * np.abs(ref[0]).max())
