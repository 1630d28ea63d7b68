"""Shared test helpers."""

import numpy as np
import pytest
from hypothesis import settings

from fcls_cli.config import ConfigBuilder

settings.register_profile("fcls", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("fcls")


def make_config(*sets, preset="fcls2001", reference=None, compensator=None):
    """A validated configuration from ``--set`` strings."""
    b = ConfigBuilder(preset)
    for s in sets:
        b.set(s)
    if reference:
        b.reference(reference)
    if compensator:
        b.compensator(compensator)
    return b.build()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
