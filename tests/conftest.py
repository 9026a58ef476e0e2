"""Test configuration: strict dtype promotion everywhere, float64 on request.

JAX's precision is a process-wide flag; the ``x64`` fixture turns float64 on for
one test and back off after it.  ``precision`` runs a test in both.
"""

import jax
import pytest

jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture
def x64():
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


@pytest.fixture(params=["float32", "float64"])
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
