"""The compiled CPU frame built at install time: ``setup.py``'s ``build_py`` compiles the C++
into the package, and the installed package then runs the compiled frame on a machine with
no compiler and nothing in its build cache.

Each case runs in fresh processes (the fast path's availability is settled once per process).
"""

from __future__ import annotations

import ctypes
import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

from crowdsync._engine import fast as F

ROOT = pathlib.Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import crowdsync as cs
    from crowdsync._engine import fast as _fast
    lib = cs.builtin_library()
    crowd = cs.Crowd(lib, 4)
    state, frame = crowd.step(crowd.init(), crowd.commands(start=[[True, False, False, False]] * 4, clip="walk"))
    print("fast", crowd.fast, "reason", cs.fast_path_reason())
    print("library", _fast._load().path == _fast.packaged_path(), _fast._load().path.parent == _fast._HERE)
    print("walk joined", frame.clip[:, 0].tolist() == [lib.index("walk")] * 4)
""")


def _env(tmp_path, **extra):
    env = {k: v for k, v in os.environ.items() if k not in ("CROWDSYNC_REQUIRE_FAST", "CROWDSYNC_FAST",
                                                            F.SOURCES_ENV, "CROWDSYNC_BUILD_FAST")}
    env.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), **extra)
    return env


@pytest.mark.skipif(F._compiler() is None, reason="no C++ compiler to build at install")
def test_build_py_puts_the_library_in_the_package_and_no_compiler_is_needed_after(tmp_path):
    lib = tmp_path / "lib"
    done = subprocess.run([sys.executable, "setup.py", "-q", "build_py", "--build-lib", str(lib)], cwd=ROOT,
                          env=_env(tmp_path), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    built = list((lib / "crowdsync" / "_engine" / "fast").glob("crowdsync_fast_*.so"))
    assert len(built) == 1, (done.stdout, done.stderr)
    # The installed package, no compiler on the PATH, an empty build cache: the packaged library runs.
    run = subprocess.run([sys.executable, "-c", SCRIPT], cwd=tmp_path, capture_output=True, text=True, timeout=900,
                         env=_env(tmp_path, PYTHONPATH=str(lib), CXX="", PATH=str(tmp_path / "empty"),
                                  CROWDSYNC_REQUIRE_FAST="1"))
    assert run.returncode == 0, run.stderr[-3000:]
    assert "fast True reason None" in run.stdout, run.stdout
    assert "library True True" in run.stdout
    assert "walk joined True" in run.stdout
    assert not (tmp_path / "xdg" / "crowdsync" / "fast").exists()  # nothing was built at run time


def test_a_failed_install_build_leaves_the_first_use_build(tmp_path):
    lib = tmp_path / "lib"
    done = subprocess.run([sys.executable, "setup.py", "-q", "build_py", "--build-lib", str(lib)], cwd=ROOT,
                          env=_env(tmp_path, CXX="", PATH=os.path.dirname(sys.executable)),
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "the compiled CPU frame was not built at install (no C++ compiler found" in done.stderr
    assert "it is built on first use instead" in done.stderr
    assert (lib / "crowdsync" / "_engine" / "fast" / "engine.cc").is_file()  # the sources ship
    assert not list((lib / "crowdsync" / "_engine" / "fast").glob("*.so"))


def test_build_out_writes_a_library_that_loads(tmp_path):
    if F._compiler() is None:
        pytest.skip("no C++ compiler")
    out = F.build(out=tmp_path / "x" / "frame.so")
    assert out == tmp_path / "x" / "frame.so" and out.is_file()
    dll = ctypes.CDLL(str(out))  # loaded, not registered with XLA (the session's library stays the one)
    dll.cs_constants.restype = dll.cs_layout.restype = ctypes.c_char_p
    F.check_constants(dll.cs_constants().decode())  # raises on a constant that differs from Python
    assert tuple(F._parse(dll.cs_layout().decode())) == F._GROUPS  # raises on a layout that differs
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == ["frame.so"]  # no work files left
