"""Test configuration: strict dtype promotion everywhere, float64 on request, and one
persistent compilation cache for the session and its subprocesses.

JAX's precision is a process-wide flag; the ``x64`` fixture turns float64 on for
one test and back off after it.  ``precision`` runs a test in both: in float32 (the
library's default) in the default job, and in float64 too in the slow job
(``pytest -m slow``), since each precision is a program of its own to compile and
run.  The default job still runs float64 through the tests that ask for ``x64``.

Compilation is most of the suite's time.  Compiled programs go to JAX's persistent
cache in pytest's cache directory (``.pytest_cache/d/jax-compilation-cache``;
``pytest --cache-clear`` empties it, ``-p no:cacheprovider`` uses a temporary one), so
that a program compiled once is loaded, not recompiled: by the notebooks, the command
line and the memory probe (subprocesses, which inherit the ``JAX_*`` variables set
here), by tests that build the same program through another ``jit``, and by the next
run.  A cache directory the user set (``JAX_COMPILATION_CACHE_DIR``) is kept.

The numba kernels' handlers of batched calls, whose members share numba's threads
(``_native.member_threads``), compile 30-60 s each cold: the default job runs vmapped
kernels on one thread (``JAXGRAN_MEMBER_THREADS=0``, unless set), the slow job on
threads (``tests/test_kernel.py``'s slow tests compare the two).
"""

import os
import shutil
import tempfile

import jax
import pytest

jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_configure(config):
    if (config.getoption("markexpr", "") or "").replace(" ", "") != "slow":
        os.environ.setdefault("JAXGRAN_MEMBER_THREADS", "0")
    cache_dir = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if not cache_dir:
        cache = getattr(config, "cache", None)
        if cache is not None:
            cache_dir = str(cache.mkdir("jax-compilation-cache"))
        else:
            cache_dir = tempfile.mkdtemp(prefix="jaxgran-test-jax-cache-")
            config.add_cleanup(lambda: shutil.rmtree(cache_dir, ignore_errors=True))
    # every program is worth keeping: the suite's are compiled under load, where even
    # small ones take seconds
    settings = {"JAX_COMPILATION_CACHE_DIR": cache_dir, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1"}
    for name, value in settings.items():
        os.environ[name] = value                          # for subprocesses
        jax.config.update(name.lower(), int(value) if name.endswith("BYTES") else
                          float(value) if name.endswith("SECS") else value)


# The files that compile the most go first: pytest-xdist hands whole files (--dist
# loadfile) to whichever worker is free, so a long file collected last would leave the
# other workers idle at the end.  Roughly longest first; the rest keep pytest's order.
# test_ed.py leads: its worker compiles the ED engine (numba, about 30 s cold) while the
# others compile JAX programs, and by their first ED test numba's cache is on disk.
HEAVY_FIRST = ("test_ed.py", "test_transforms.py", "test_dynamics.py", "test_contacts.py", "test_checkpoint.py",
               "test_accelerate.py", "test_sweep.py", "test_sensitivity.py", "test_accuracy.py",
               "test_memory.py", "test_violent.py", "test_jams.py", "test_geometry.py",
               "test_cli.py", "test_cd_contacts.py", "test_ed_hard.py", "test_paper.py", "test_input_checks.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))     # stable: files keep their order


@pytest.fixture
def x64():
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


@pytest.fixture(params=["float32", pytest.param("float64", marks=pytest.mark.slow)])
def precision(request):
    jax.config.update("jax_enable_x64", request.param == "float64")
    yield request.param
    jax.config.update("jax_enable_x64", False)


@pytest.fixture(autouse=True, scope="session")
def _relaxed_pile_cache(tmp_path_factory):
    """Relaxed piles made by the tests go to a temporary cache, not the user's."""
    import os

    old = os.environ.get("JAXGRAN_CACHE")
    os.environ["JAXGRAN_CACHE"] = str(tmp_path_factory.mktemp("jaxgran-cache"))
    yield
    if old is None:
        os.environ.pop("JAXGRAN_CACHE", None)
    else:
        os.environ["JAXGRAN_CACHE"] = old
