"""What a benchmark says when something it needs is missing (shared by the benchmark scripts)."""

import importlib.util

CAPTURES = ("real motion captures from the CMU Graphics Lab Motion Capture Database "
            "(mocap.cs.cmu.edu) in Bruce Hahne's (cgspeed) BVH conversions; the "
            "documentation page 'Data and acknowledgement' (docs/pages/guide/data.md) lists the files, "
            "the folder layout and where to download them")


def missing_clip(path) -> SystemExit:
    """The one-line exit of a benchmark that cannot find a capture."""
    return SystemExit(f"missing clip {path}: this benchmark reads {CAPTURES}; pass --mocap DIR "
                      "(or set CROWDSYNC_MOCAP) to the folder that holds cmu_mb2/, cmu_max/, ...")


def have(module: str) -> bool:
    """Whether an optional module can be imported (without importing it)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


BENCH_EXTRA = 'pip install -e ".[bench]"'
"""The install command of the benchmarks' optional dependencies (numba)."""
