import numpy as np
import pytest

from emmae.codegen import FunctionSet, Registry
from emmae.models import load_aircraft


@pytest.fixture(scope="session")
def aircraft():
    return load_aircraft()


@pytest.fixture(scope="session")
def registry(aircraft):
    return Registry(aircraft)


@pytest.fixture(scope="session")
def compiled(registry):
    """The default aircraft's functions from the compiled generated C (strict flags)."""
    return FunctionSet(registry=registry, backend="compiled")


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)
