"""Strict numerics for every test (as equinox and diffrax do), and the hypothesis profiles.

Profiles (property tests set no ``max_examples`` or ``derandomize`` of their own):

- ``ci`` (the default, also under ``CI=true``): derandomized, so a run cannot fail on a
  new random draw; every run tries the same examples.
- ``explore``: random and long (1000 examples per test, or ``CROWDSYNC_EXPLORE_EXAMPLES``),
  to search for new failures before a change lands
  (``pytest tests/test_oracle.py --hypothesis-profile explore --hypothesis-show-statistics``).
  Keep every failure it finds as an ``@example`` or an explicit test.
"""

import os
import pathlib

import jax
import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, max_examples=100, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True,
                          max_examples=int(os.environ.get("CROWDSYNC_EXPLORE_EXAMPLES", "1000")))
# ``--hypothesis-profile NAME`` (hypothesis' pytest plugin) overrides this default.
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")

MOCAP = pathlib.Path(os.environ.get("CROWDSYNC_MOCAP", pathlib.Path(__file__).resolve().parents[2] / "shared" / "mocap"))


@pytest.fixture(scope="session")
def mocap_dir() -> pathlib.Path:
    """The shared CMU clips (../shared/mocap beside the checkout); skips where absent."""
    if not MOCAP.is_dir():
        pytest.skip(f"shared mocap folder not found at {MOCAP} (set CROWDSYNC_MOCAP)")
    return MOCAP


@pytest.fixture(scope="module", params=["xla", "cpu"])
def both_backends(request):
    """Runs a module's tests on both crowd engines: the XLA engine (``CROWDSYNC_FAST=0``:
    ``backend="auto"`` falls back to it) and the compiled CPU frame (skipped where it is not
    available; under ``CROWDSYNC_REQUIRE_FAST=1`` that fails instead, naming why). Opt in
    with ``pytestmark = pytest.mark.usefixtures("both_backends")``."""
    from crowdsync._engine import fast as _fast

    with pytest.MonkeyPatch.context() as mp:
        if request.param == "xla":
            mp.setenv("CROWDSYNC_FAST", "0")
        elif not _fast.available():  # (raises BuildError under CROWDSYNC_REQUIRE_FAST=1)
            pytest.skip(f"the compiled CPU frame is not available: {_fast.reason()}")
        yield request.param


def _mappings() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_kernels():
    """Drops JAX's compiled kernels after each test module.

    Every executable XLA:CPU compiles keeps its code in memory mappings of its own, and the
    suite compiles thousands: kept in JAX's caches for the whole session they reached Linux's
    limit of 65 530 mappings per process (``vm.max_map_count``), where the next compile
    fails and the process crashes unwinding the error. A module's kernels are not reused by
    the next module (the persistent compilation cache serves what is), so they go with it.
    ``CROWDSYNC_TEST_MAPPINGS=1`` prints the process's mappings after each module.
    """
    yield
    before = _mappings()
    jax.clear_caches()
    if os.environ.get("CROWDSYNC_TEST_MAPPINGS"):
        import gc

        gc.collect()
        print(f"\n[memory mappings: {before} after the module, {_mappings()} once its kernels are dropped]")
