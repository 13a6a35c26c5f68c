"""The experiments' commands as the tests start them: their paths, and the environment that
points them at the tests' persistent compilation cache (tests/.jax_cache, or
$MPQJAX_TEST_CACHE), so a subprocess reuses what the suite compiled before."""

import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERIMENTS = os.path.join(ROOT, "experiments")
RUN = os.path.join(EXPERIMENTS, "run.py")


def env():
    """os.environ with MPQJAX_CACHE_DIR set to the tests' cache."""
    return dict(os.environ, MPQJAX_CACHE_DIR=os.environ.get(
        "MPQJAX_TEST_CACHE", os.path.join(ROOT, "tests", ".jax_cache")))
