"""Long runs (SPEC §8): five simulated minutes of random traffic through ``Crowd.run``.

The CI version of ``benchmarks/soak.py`` (which runs 1 000 characters for an hour), with
the same checks, imported from it: 32 characters (4 of them reference characters that
play one cyclic clip from frame 0 and nothing else), 18 000 frames at 60 Hz in chunks of
600, random starts, stops, resets and rates. No ERR, no NaN, no overflow; every counter
and index of the state stays bounded; ages saturate at ``2**30`` (pushed there before the
last chunk); and the reference characters' motion times match a float64 prediction.

32 characters and 600-frame chunks are the shapes of tests/test_fuzz.py and
tests/test_determinism.py: in one session they share one compiled ``Crowd.run``.
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

import pytest

_PATH = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"
_spec = importlib.util.spec_from_file_location("crowdsync_benchmark_soak", _PATH)
soak = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = soak  # dataclasses look their module up while the class is built
_spec.loader.exec_module(soak)

CHARACTERS = 32
SECONDS = 300.0
CHUNK = 600
# A frame lasts 1/60 s: 1 ms of motion time error is 6 % of a frame.
TOL_ACCURACY = 1e-3


@pytest.fixture(scope="module")
def result():
    return soak.run_soak(CHARACTERS, SECONDS, chunk=CHUNK, seed=1, progress=False)


def test_five_minutes_without_a_violation(result):
    assert result["frames"] == 18_000 and result["simulated_seconds"] == SECONDS
    assert result["violations"] == [], "\n".join(result["violations"])
    # The traffic did something: joins, drops (busy slots, max_start_delay), idle cuts,
    # ignored stops, pending requests.
    fl = result["flags"]
    assert fl["joined"] > 1000 and fl["dropped"] > 100 and fl["cut"] > 100, fl
    assert fl["stop_ignored"] > 100 and fl["pending_frames"] > 1000, fl
    assert fl["overflow"] == 0 and fl["rate_clamped"] == 0, fl
    assert result["commands"]["resets"] > 10
    assert result["ages_saturated"] > 0


def test_motion_time_after_five_minutes_is_accurate(result):
    """The reference characters' motion time against ``tau0 + (k + 1)·fl32(rate·dt) mod
    cycle`` in float64: far below a frame after five minutes, and far below what a
    growing float32 clock gives (the baseline computed beside it)."""
    first, last = result["err_first_second"], result["err_last_second"]
    assert first < 1e-6, first
    assert last < TOL_ACCURACY, last
    assert result["err_max"] < TOL_ACCURACY
    assert last < result["float32_clock_err_last_chunk"] / 10, result


def test_last_second_is_as_precise_as_the_first(result):
    first, last = result["err_first_second"], result["err_last_second"]
    assert last <= max(4 * first, 5e-7), (first, last)
