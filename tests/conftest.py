"""Shared test setup: a persistent XLA cache and the compiled functions many tests reuse.

JAX compilation dominates this suite's time, so compiled programs are module- or session-scoped
fixtures and sizes are tiny. The persistent cache (tests/.jax_cache, or $MPQJAX_TEST_CACHE) makes
a second run of the suite much faster.
"""

import os

# LLVM's optimisations are about 40% of XLA's CPU compile time and buy run time the tests'
# tiny programs do not need (a tiny cartpole training program: XLA compile 31.9 s -> 18.6 s,
# the same numbers). Set before JAX starts its backend; run.py and figures.py started by the
# tests inherit it. The persistent cache keys on XLA_FLAGS, so this never mixes with a run's.
os.environ["XLA_FLAGS"] = " ".join(
    [os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0"]).strip()

import jax  # noqa: E402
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


# The heaviest test files first (pytest's --durations output, which CI prints, shows which).
# pytest-xdist's --dist loadfile hands files to the workers in collection order; longest first,
# the two workers end close together instead of one waiting on a long file handed out last.
# Files not named keep their order, after these.
_HEAVY_FIRST = ("test_figures.py", "test_gpu_check.py", "test_cli.py", "test_c_physics.py", "test_reliability.py",
                "test_train.py", "test_cluster.py", "test_integrity.py", "test_pen.py",
                "test_sharding.py", "test_panels.py", "test_peg.py", "test_ppo.py",
                "test_failures.py", "test_docs.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(rank)))
