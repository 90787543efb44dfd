"""Strict numerics for every test (as equinox and diffrax do), and the hypothesis profiles.

Profiles (property tests set no ``max_examples`` or ``derandomize`` of their own):

- ``ci`` (the default, also under ``CI=true``): derandomized, so a run cannot fail on a
  new random draw; every run tries the same examples.
- ``explore``: random and long (1000 examples per test, or ``CROWDSYNC_EXPLORE_EXAMPLES``),
  to search for new failures before a change lands
  (``pytest tests/test_oracle.py --hypothesis-profile explore --hypothesis-show-statistics``).
  Keep every failure it finds as an ``@example`` or an explicit test. To run every
  property test (marker ``property``, given here to each ``@given`` test) that way::

      HYPOTHESIS_PROFILE=explore python -m pytest -m property
      HYPOTHESIS_PROFILE=explore CROWDSYNC_EXPLORE_EXAMPLES=200 python -m pytest -m property tests/test_oracle.py

Running the suite (pyproject.toml's ``[tool.pytest.ini_options]``):

- ``python -m pytest`` is the whole suite, on two workers (pytest-xdist, ``-n 2``; ``-n 0``
  runs in one process, for a debugger or ``-x``). ``--dist loadgroup``: each test module runs
  on one worker (its module fixtures and compiled kernels built once), the slowest modules
  first (:data:`SLOW_FIRST`; ``--no-loadscope-reorder`` keeps that order, where xdist would
  start the modules with the most tests) so that the two workers end together.
- Marker ``heavy``: tests that need a large tool or package installed beside the Python
  dependencies (Blender, Chromium, the Khronos glTF validator, JuPedSim, numba); each skips
  with a message where its tool is missing. CI (``.ci/run``) installs Blender, Chromium and
  the validator in the background while it runs ``python -m pytest -m "not heavy"``, then
  runs ``python -m pytest -m heavy``: the two lanes are the whole suite.
- JAX's persistent compilation cache is one folder for the whole session, its workers and
  the subprocesses the tests start (``JAX_COMPILATION_CACHE_DIR``, kept if already set;
  else crowdsync's folder, ``$XDG_CACHE_HOME/crowdsync/jax``), and keeps every kernel that
  took 0.1 s or more to compile: a kernel compiled by one test module is loaded by the next
  one that needs it, on either worker, and by the next run.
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


def _compilation_cache() -> str:
    """The session's compile-cache folder, set for this process and the subprocesses it starts."""
    from crowdsync import _xla

    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(_xla.cache_folder())
    pathlib.Path(folder).mkdir(parents=True, exist_ok=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
    return folder


COMPILATION_CACHE = _compilation_cache()

# Test modules that take a minute or more (mostly compiling crowd steps), started first.
SLOW_FIRST = ("test_fast_params", "test_crowd", "test_synchronize", "test_state_storage", "test_fast_engine", "test_population",
              "test_cli", "test_engine_paths", "test_fast_fallback", "test_fast", "test_rigpose", "test_readme",
              "test_determinism", "test_benchmarks", "test_oracle", "test_notebooks", "test_sharding",
              "test_constraints", "test_baselines")


# Modules that play the same compiled crowd steps run one after the other on one worker (the
# first compiles, the next load from the cache), not side by side each compiling its own.
SAME_WORKER = {
    "test_oracle": "test_synchronize", "test_plot": "test_synchronize",   # the 6-clip library scans
    "test_fast_engine": "test_fast",                                       # 24 characters, 96 frames
    "test_soak": "test_determinism", "test_fuzz": "test_determinism",      # built-in library, 32 x 600
}


def pytest_collection_modifyitems(config, items):
    """Marks ``@given`` tests ``property``, gives each module its ``xdist_group`` (its own, or
    :data:`SAME_WORKER`'s; unless a test names one) and puts the :data:`SLOW_FIRST` modules
    first, in that order."""
    for item in items:
        if getattr(getattr(item, "obj", None), "is_hypothesis_test", False):
            item.add_marker(pytest.mark.property)
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(SAME_WORKER.get(item.path.stem, item.path.stem)))
    rank = {name: k for k, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.stem, len(rank)))  # stable: collection order within

MOCAP = pathlib.Path(os.environ.get("CROWDSYNC_MOCAP", pathlib.Path(__file__).resolve().parents[2] / "shared" / "mocap"))


@pytest.fixture(scope="module")
def lib():
    """The built-in clip library (a module's own ``lib`` fixture overrides it)."""
    import crowdsync as cs

    return cs.builtin_library()


@pytest.fixture(scope="module")
def rig(lib):
    """The built-in library's rotation rig (:func:`crowdsync.pose.make_rig_library`)."""
    import crowdsync as cs

    return cs.pose.make_rig_library(lib)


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
