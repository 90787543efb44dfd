"""Without a C++ compiler (or with ``CROWDSYNC_FAST=0``) crowds run the XLA engine, and say why.

Each case runs in a fresh process: the fast path's availability is settled once per process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import crowdsync as cs
    from crowdsync._engine import fast as _fast
    lib = cs.builtin_library()
    crowd = cs.Crowd(lib, 4)
    state, frame = crowd.step(crowd.init(), crowd.commands(start=[[True, False, False, False]] * 4, clip="walk"))
    print("fast", crowd.fast, "available", cs.fast_path_available())
    print("reason", cs.fast_path_reason())
    print("walk joined", frame.clip[:, 0].tolist() == [lib.index("walk")] * 4)
    try:
        cs.Crowd(lib, 4, backend="cpu")
    except _fast.BuildError as e:
        print("cpu refused:", e)
""")


def _run(tmp_path, **env):
    # XDG_CACHE_HOME: no compiled CPU frame built before; the XLA engine's kernels come from
    # the session's JAX compilation cache (JAX_COMPILATION_CACHE_DIR, tests/conftest.py).
    full = dict(os.environ, XDG_CACHE_HOME=str(tmp_path), **env)
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=full, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_no_compiler_runs_the_xla_engine_and_says_why(tmp_path):
    out = _run(tmp_path, CXX="", PATH=str(tmp_path / "empty"))
    assert "fast False available False" in out
    assert "reason no C++ compiler found (set CXX, or install g++ or clang++)" in out
    assert "cpu refused: backend: 'cpu' asked for, but the compiled CPU frame is not available: no C++ compiler" in out
    assert "walk joined True" in out  # the XLA engine stepped the crowd


def test_crowdsync_fast_0_turns_it_off(tmp_path):
    out = _run(tmp_path, CROWDSYNC_FAST="0")
    assert "fast False available False" in out
    assert "reason turned off (CROWDSYNC_FAST=0)" in out
    assert "cpu refused: backend: 'cpu' asked for" in out
    assert "walk joined True" in out
