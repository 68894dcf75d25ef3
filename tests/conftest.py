"""Test-session setup: a persistent XLA compilation cache shared by all test processes.

Only the tests do this (the library never touches global JAX settings on import). The cache
lives under pytest's cache dir, so repeated runs and xdist workers reuse compiled physics.
"""

from __future__ import annotations

import os

import jax
import pytest


def pytest_configure(config: pytest.Config) -> None:
    cache = os.environ.get("RISKDR_TEST_JAX_CACHE") or str(
        config.rootpath / ".pytest_cache" / "jax-cache")
    os.makedirs(cache, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
