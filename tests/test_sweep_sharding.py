"""jaxgran.sweep with its batch axis sharded over 4 fake CPU devices equals the same
sweep on one device, each device mapping its own members (``batching="map"``, what
``"auto"`` picks with a device per core) or the batch vmapped (a subprocess: the device count is fixed at JAX's start)."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

SCRIPT = textwrap.dedent("""
    import sys, jax, numpy as np, jaxgran as jg
    from jaxgran import scenes
    assert jax.device_count() == 4, jax.devices()
    scene, params, state = scenes.falling_pile("b", n=20, relaxed=False)
    grid = jg.grid(base=params, mu_wall=[0.1, 0.6, 1.2])        # B = 3: padded to 4
    solver = jg.Solver(dt=1e-5, sweeps=10)
    kw = dict(every=1e-4, observe=("states", "com"), progress=False)
    sharded = jg.sweep(scene, grid, state, solver, 3e-4, batching=sys.argv[2], **kw)
    single = jg.sweep(scene, grid, state, solver, 3e-4, devices=jax.devices()[:1], batching="map", **kw)
    assert sharded.info["devices"] == 4 and single.info["devices"] == 1
    auto = jg.sweeps.auto_batching(jax.devices(), solver, 4)
    assert sharded.info["batching"] == {"auto": auto, "vmap": "vmap"}[sys.argv[2]]
    np.savez(sys.argv[1], x4=sharded.observed["x"], x1=single.observed["x"],
             c4=sharded.observed["com"], c1=single.observed["com"], f4=sharded.final.x, f1=single.final.x)
""")


@pytest.mark.slow   # a fresh process compiling two programs (~30 s)
@pytest.mark.parametrize("batching", ["auto", "vmap"])
def test_sharded_over_four_fake_devices_equals_unsharded(tmp_path, batching):
    out = tmp_path / "out.npz"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(out), batching], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    z = np.load(out)
    assert z["x4"].shape == (3, 4, 20, 2)
    assert not np.array_equal(z["x4"][0], z["x4"][2])          # the members differ
    np.testing.assert_array_equal(z["x4"], z["x1"])
    np.testing.assert_array_equal(z["c4"], z["c1"])
    np.testing.assert_array_equal(z["f4"], z["f1"])
