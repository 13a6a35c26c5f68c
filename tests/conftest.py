"""Shared test setup: a persistent XLA cache and the compiled functions many tests reuse.

JAX compilation dominates this suite's time, so compiled programs are module- or session-scoped
fixtures and sizes are tiny. The persistent cache (tests/.jax_cache, or $MPQJAX_TEST_CACHE) makes
a second run of the suite much faster.
"""

import os

import jax
import pytest

_CACHE = os.environ.get("MPQJAX_TEST_CACHE",
                        os.path.join(os.path.dirname(__file__), ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
# Two CPU devices (on any core count) for the particle-split tests; every other test runs on
# the default device 0, and PPO is pinned to one device.
jax.config.update("jax_num_cpu_devices", 2)


@pytest.fixture(scope="session")
def cartpole():
    import mpqjax.envs as envs
    return envs.make("cartpole")
