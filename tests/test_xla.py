"""crowdsync turns JAX's persistent compile cache on when its engine loads, and sets its XLA
flag at ``import crowdsync`` (warning when that comes too late).

Each case runs in a fresh interpreter (the settings apply once per process), with its own
``XDG_CACHE_HOME`` so that nothing touches the user's ``~/.cache``.
"""

import json
import os
import platform
import subprocess
import sys

import pytest

from crowdsync import _xla as crowdsync_xla

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

REPORT = ("import json, jax, crowdsync; crowdsync.Crowd; "
          "print(json.dumps([crowdsync._xla.CACHE_DIR, jax.config.jax_compilation_cache_dir]))")


def _python(code, tmp_path, **env):
    e = {k: v for k, v in os.environ.items()
         if k not in ("JAX_COMPILATION_CACHE_DIR", "CROWDSYNC_NO_CACHE", "CROWDSYNC_KEEP_XLA_FLAGS",
                      "XLA_FLAGS")}
    e.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), PYTHONPATH=ROOT, **env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e,
                          timeout=300, cwd=str(tmp_path))


def test_cache_is_on_by_default_in_crowdsyncs_folder(tmp_path):
    r = _python(REPORT, tmp_path)
    assert r.returncode == 0, r.stderr
    ours, jax_dir = json.loads(r.stdout.strip().splitlines()[-1])
    expected = str(tmp_path / "xdg" / "crowdsync" / "jax")
    assert ours == jax_dir == expected
    assert os.path.isdir(expected)
    assert "RuntimeWarning" not in r.stderr


def test_opt_out_and_a_folder_the_user_chose(tmp_path):
    r = _python(REPORT, tmp_path, CROWDSYNC_NO_CACHE="1")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == [None, None]
    mine = str(tmp_path / "mine")
    r = _python(REPORT, tmp_path, JAX_COMPILATION_CACHE_DIR=mine)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == [mine, mine]
    r = _python(f"import jax; jax.config.update('jax_compilation_cache_dir', {mine!r}); " + REPORT,
                tmp_path)
    assert json.loads(r.stdout.strip().splitlines()[-1]) == [mine, mine]


def test_a_second_process_reads_the_kernels_back(tmp_path):
    """A compile that the first process stores, the second finds in the folder (a cache hit)."""
    code = ("import crowdsync, jax, jax.numpy as jnp\n"
            "crowdsync.Crowd\n"
            "from jax._src import monitoring\n"
            "hits = []\n"
            "monitoring.register_event_listener(lambda e, **k: hits.append(e) if 'cache_hits' in e else None)\n"
            "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0)\n"
            "f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) * 3.0) - x.sum())\n"
            "f(jnp.arange(7.0)).block_until_ready()\n"
            "print(len(hits), crowdsync._xla.cached_kernels(crowdsync._xla.CACHE_DIR))\n")
    first = _python(code, tmp_path)
    assert first.returncode == 0, first.stderr
    hits1, stored1 = map(int, first.stdout.split())
    assert hits1 == 0 and stored1 >= 1
    second = _python(code, tmp_path)
    hits2, stored2 = map(int, second.stdout.split())
    assert hits2 >= 1 and stored2 == stored1


@pytest.mark.parametrize("computed_first", [False, True])
def test_one_line_warning_when_jax_already_computed(tmp_path, computed_first):
    pre = "import jax.numpy as jnp; (jnp.ones(3) + 1).block_until_ready(); " if computed_first else \
          "import jax; "
    r = _python(pre + "import crowdsync; import os; print(os.environ['XLA_FLAGS'])", tmp_path)
    assert r.returncode == 0, r.stderr
    assert "xla_cpu_experimental_ynn_fusion_type=-reduce" in r.stdout
    if platform.machine().lower() in ("x86_64", "amd64"):
        assert "--xla_cpu_max_isa=AVX" in r.stdout  # no FMA: the two crowd engines round alike
    if crowdsync_xla._jaxlib_at_least(0, 10):  # the crowd step's compile time (crowdsync/_xla.py)
        assert "--xla_cpu_use_fusion_emitters=false" in r.stdout
        assert "--xla_llvm_disable_expensive_passes=true" in r.stdout
    warned = [line for line in r.stderr.splitlines() if "RuntimeWarning" in line]
    if computed_first:
        assert len(warned) == 1 and "imported after JAX had already computed" in warned[0], r.stderr
    else:
        assert warned == [], r.stderr
    # Flags the user set are theirs: no change, no warning.
    r = _python(pre + "import crowdsync", tmp_path,
                XLA_FLAGS="--xla_cpu_experimental_ynn_fusion_type= --xla_cpu_max_isa=AVX2")
    assert "RuntimeWarning" not in r.stderr


def test_a_compile_flag_the_user_set_is_kept(tmp_path):
    r = _python("import crowdsync, os; print(os.environ['XLA_FLAGS'])", tmp_path,
                XLA_FLAGS="--xla_cpu_use_fusion_emitters=true")
    assert r.returncode == 0, r.stderr
    flags = r.stdout.split()
    assert "--xla_cpu_use_fusion_emitters=true" in flags
    assert "--xla_cpu_use_fusion_emitters=false" not in flags
    if crowdsync_xla._jaxlib_at_least(0, 10):
        assert "--xla_llvm_disable_expensive_passes=true" in flags
