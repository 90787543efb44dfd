"""Without the compiled CPU frame crowds run the XLA engine and say why, once; under
``CROWDSYNC_REQUIRE_FAST=1`` they raise, and the tests that would skip fail.

Each case runs in a fresh process: the fast path's availability is settled once per process.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys
import textwrap

TESTS = pathlib.Path(__file__).resolve().parent

SCRIPT = textwrap.dedent("""
    import crowdsync as cs
    from crowdsync._engine import fast as _fast
    lib = cs.builtin_library()
    crowd = cs.Crowd(lib, 4)
    state, frame = crowd.step(crowd.init(), crowd.commands(start=[[True, False, False, False]] * 4, clip="walk"))
    state, frame = crowd.step(state)
    print("fast", crowd.fast, "available", cs.fast_path_available(), cs.Crowd(lib, 2).fast)
    print("reason", cs.fast_path_reason())
    print("walk joined", frame.clip[:, 0].tolist() == [lib.index("walk")] * 4)
    try:
        cs.Crowd(lib, 4, backend="cpu")
    except _fast.BuildError as e:
        print("cpu refused:", e)
""")


def _run(tmp_path, script=SCRIPT, args=("-c",), ok=True, **env):
    full = {k: v for k, v in os.environ.items() if k not in ("CROWDSYNC_REQUIRE_FAST", "CROWDSYNC_FAST")}
    # XDG_CACHE_HOME: no compiled CPU frame built before; the XLA engine's kernels come from
    # the session's JAX compilation cache (JAX_COMPILATION_CACHE_DIR, tests/conftest.py).
    full.update(XDG_CACHE_HOME=str(tmp_path), **env)
    # The sources from a copy: a library installed in the package (an editable install's)
    # would otherwise run without a compiler, and these cases are about building one.
    src = tmp_path / "sources"
    src.mkdir(exist_ok=True)
    here = TESTS.parent / "crowdsync" / "_engine" / "fast"
    for name in (p.name for p in here.iterdir() if p.suffix in (".h", ".cc")):
        (src / name).write_text((here / name).read_text())
    full.setdefault("CROWDSYNC_FAST_SOURCES", str(src))
    done = subprocess.run([sys.executable, *args, *([script] if script else [])], env=full, capture_output=True,
                          text=True, timeout=900, cwd=TESTS.parent)
    if ok:
        assert done.returncode == 0, done.stderr[-3000:]
    return done


def _warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if "FastPathWarning" in line]


def test_no_compiler_runs_the_xla_engine_and_says_why_once(tmp_path):
    done = _run(tmp_path, CXX="", PATH=str(tmp_path / "empty"))
    out = done.stdout
    assert "fast False available False False" in out
    assert "reason no C++ compiler found (set CXX, or install g++ or clang++)" in out
    assert "cpu refused: backend: 'cpu' asked for, but the compiled CPU frame is not available: no C++ compiler" in out
    assert "walk joined True" in out  # the XLA engine stepped the crowd
    lines = _warnings(done.stderr)
    assert len(lines) == 1, done.stderr  # three crowds, two steps, one warning
    assert "crowds run the XLA engine" in lines[0] and "no C++ compiler found" in lines[0]


def test_a_failed_build_says_so(tmp_path):
    done = _run(tmp_path, CXX="false")  # a "compiler" that fails at once
    assert "fast False available False" in done.stdout
    lines = _warnings(done.stderr)
    assert len(lines) == 1 and "the C++ build failed: exit code 1" in lines[0], done.stderr


def test_crowdsync_fast_0_turns_it_off_quietly(tmp_path):
    done = _run(tmp_path, CROWDSYNC_FAST="0", CROWDSYNC_REQUIRE_FAST="1")  # the opt-out wins
    out = done.stdout
    assert "fast False available False" in out
    assert "reason turned off (CROWDSYNC_FAST=0)" in out
    assert "cpu refused: backend: 'cpu' asked for" in out
    assert "walk joined True" in out
    assert not _warnings(done.stderr), done.stderr


def test_require_fast_raises_instead_of_falling_back(tmp_path):
    script = textwrap.dedent("""
        import crowdsync as cs
        crowd = cs.Crowd(cs.builtin_library(), 4)
        crowd.step(crowd.init())
    """)
    done = _run(tmp_path, script, ok=False, CXX="", PATH=str(tmp_path / "empty"), CROWDSYNC_REQUIRE_FAST="1")
    assert done.returncode != 0
    assert ("BuildError: CROWDSYNC_REQUIRE_FAST=1, but the compiled CPU frame is not available: no C++ compiler "
            "found") in done.stderr, done.stderr[-3000:]


def test_require_fast_turns_the_skips_into_failures(tmp_path):
    # Without a compiler the compiled-frame tests skip; under CROWDSYNC_REQUIRE_FAST=1 (CI)
    # they fail, both a test_fast* module and a both_backends one.
    tests = ["tests/test_fast.py::test_ctypes_entry_equals_the_custom_call",
             "tests/test_population.py::test_bad_spawn_and_init_name_the_field"]
    args = ("-m", "pytest", "-p", "no:cacheprovider", "-rsE", "-k", "cpu or ctypes", *tests)
    env = dict(CXX="", PATH=str(tmp_path / "empty"))
    skipped = _run(tmp_path, None, args, ok=False, **env)
    assert skipped.returncode == 0 and re.search(r"\b2 skipped\b", skipped.stdout), skipped.stdout[-3000:]
    failed = _run(tmp_path, None, args, ok=False, CROWDSYNC_REQUIRE_FAST="1", **env)
    assert failed.returncode != 0 and re.search(r"\b2 errors?\b", failed.stdout), failed.stdout[-3000:]
    assert len(re.findall(r"^ERROR tests/", failed.stdout, re.M)) == 2, failed.stdout[-3000:]
    assert "CROWDSYNC_REQUIRE_FAST=1, but the compiled CPU frame is not available" in failed.stdout


POSE_SCRIPT = textwrap.dedent("""
    import types
    import numpy as np
    import crowdsync as cs
    from crowdsync._engine import fast as _fast
    rig = cs.pose.make_rig_library(cs.builtin_library())
    fr = types.SimpleNamespace(clip=np.full((2, 4), -1, np.int32), motion_time=np.zeros((2, 4), np.float32),
                               weight=np.zeros((2, 4), np.float32), neutral=np.ones(2, np.float32),
                               neutral_time=np.zeros(2, np.float32))
    st, pose = cs.pose.pose_frame(rig, cs.pose.init_pose_state(4, 2), fr, 1 / 60)
    st, pose = cs.pose.pose_frame(rig, st, fr, 1 / 60)
    print("posed", pose.positions.shape)
    try:
        cs.pose.pose_frame(rig, st, fr, 1 / 60, backend="cpu")
    except _fast.BuildError as e:
        print("cpu refused:", e)
""")


def test_the_pose_stage_falls_back_as_the_frame_does(tmp_path):
    """Without a compiler ``pose_frame`` runs the JAX stages, with the one warning of the
    process; ``backend="cpu"`` refuses, and under ``CROWDSYNC_REQUIRE_FAST=1`` it raises."""
    env = dict(CXX="", PATH=str(tmp_path / "empty"))
    done = _run(tmp_path, POSE_SCRIPT, **env)
    assert "posed (2, 18, 3)" in done.stdout
    assert ("cpu refused: backend: 'cpu' asked for, but the compiled CPU pose stage is not available: no C++ "
            "compiler") in done.stdout
    lines = _warnings(done.stderr)
    assert len(lines) == 1 and "no C++ compiler found" in lines[0], done.stderr
    failed = _run(tmp_path, POSE_SCRIPT, ok=False, CROWDSYNC_REQUIRE_FAST="1", **env)
    assert failed.returncode != 0
    assert "BuildError: CROWDSYNC_REQUIRE_FAST=1, but the compiled CPU frame is not available" in failed.stderr
