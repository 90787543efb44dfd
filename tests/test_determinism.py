"""Determinism (SPEC §8) and flags, not silence (SPEC §9).

Determinism: one workload (32 characters, two 600-frame chunks of random traffic with
random rates through ``Crowd.run``) gives bit-identical frames and final state twice in
this process and in two subprocesses (one compiling afresh, one loading that compile
from a JAX compilation cache); sharded over two devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=2``, a subprocess, with
``crowdsync._engine.shard``) its integer and boolean outputs are identical and its floats equal
within ``TOL_SHARD``. The subprocesses start at the first test and are collected by the
tests that need them.

Flags: every anomaly is provoked and found in the frame output: overflow of boundary
crossings (a huge rate, a huge dt), dropped starts (busy slot, ``max_start_delay``, a stop
while pending), a rule-3 release, a rate that arrives non-positive or NaN inside jit
(clamped, ``rate_clamped``), a step clamped to ``min_step`` (``clamped``), an ignored stop.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import crowdsync as cs

# Floats of a sharded run against one device: XLA may fuse a half-size batch differently;
# motion times are about 1 s, so this is a few float32 ulps.
TOL_SHARD = 1e-6

# The workload, run here with exec() and in the subprocesses as a script. The shapes (the
# built-in library, 32 characters, 600-frame chunks) are those of test_soak.py and
# test_fuzz.py, so in one session the in-process runs reuse their compiled Crowd.run.
WORKLOAD = textwrap.dedent(r'''
    import sys
    import jax
    import numpy as np
    import crowdsync as cs

    N, A, F, CHUNKS = 32, 4, 600, 2

    def traffic(crowd, lib, rng):
        big = cs.Crowd(lib, F * N, slots=A)
        cyclic = np.array([c.cyclic for c in lib.clips])
        event = rng.random(F * N) < 1 / 30
        slot = rng.integers(0, A, F * N)
        onehot = (np.arange(A) == slot[:, None]) & event[:, None]
        kind = rng.random((F * N, 1))
        clip = rng.integers(0, len(lib), (F * N, A))
        cmds = big.commands(
            start=onehot & (kind < 0.6), clip=clip, priority=rng.choice([0.0, 1.0, 2.5], (F * N, A)),
            fade_in=rng.choice([0.0, 0.15, 0.4], (F * N, A)), fade_out=rng.choice([0.0, 0.2], (F * N, A)),
            entry=cyclic[clip] & (rng.random((F * N, A)) < 0.3), stop=onehot & (kind >= 0.6) & (kind < 0.97),
            stop_fade=rng.choice([np.nan, 0.0, 0.3], (F * N, A)), reset=event & (kind[:, 0] >= 0.97))
        return jax.tree_util.tree_map(lambda x: x.reshape((F, N) + x.shape[1:]), cmds)

    def workload(sharded=False):
        """Frames and final state (NumPy) of the random traffic; ``sharded``: over every device."""
        lib = cs.builtin_library()
        crowd = cs.Crowd(lib, N, slots=A, window=5)
        rng = np.random.default_rng(2024)
        state = crowd.init()
        if sharded:
            from crowdsync._engine.shard import make_mesh, shard_commands, shard_state
            mesh = make_mesh()
            state = shard_state(state, mesh)
        out = {}
        for c in range(CHUNKS):
            cmds = traffic(crowd, lib, rng)
            rate = rng.uniform(0.5, 2.0, N).astype(np.float32)
            if sharded:
                cmds = shard_commands(cmds, mesh)
            state, fr = crowd.run(state, cmds, 1 / 60, rate)
            if sharded:
                assert len(fr.clip.sharding.device_set) == len(jax.devices()) == 2, fr.clip.sharding
            for name, x in fr._asdict().items():
                if x is not None:
                    out.setdefault("frame." + name, []).append(np.asarray(x))
        out = {k: np.concatenate(v) for k, v in out.items()}
        for path, x in jax.tree_util.tree_flatten_with_path(state)[0]:
            out["state" + jax.tree_util.keystr(path)] = np.asarray(x)
        return out

    if __name__ == "__main__":
        np.savez(sys.argv[2], **workload(sharded=sys.argv[1] == "sharded"))
''')

_NS: dict = {}
exec(compile(WORKLOAD, "<determinism workload>", "exec"), _NS)  # noqa: S102 - our own code


def _env(devices: int) -> dict:
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    flags = " ".join(f for f in flags.split() if "xla_force_host_platform_device_count" not in f)
    if devices > 1:
        flags += f" --xla_force_host_platform_device_count={devices}"
    env["XLA_FLAGS"] = flags.strip()
    env.pop("JAX_NUM_CPU_DEVICES", None)
    return env


class _Runs:
    """The subprocesses: ``a`` (one device, a fresh compile that it also writes to a
    private JAX compilation cache) and ``two`` (two devices) start together; ``b`` (one
    device) starts once ``a`` is done and loads its executable from that cache, so the
    two one-device processes run the same executable while this process compiled its own.
    Each is collected on first use."""

    def __init__(self, tmp):
        self.tmp = tmp
        self.script = tmp / "workload.py"
        self.script.write_text(WORKLOAD)
        self.cache = tmp / "jax_cache"
        self.cache.mkdir()
        self.paths, self.procs, self.results = {}, {}, {}
        self._start("a", "plain", 1, cache=True)
        self._start("two", "sharded", 2, cache=False)

    def _start(self, name: str, mode: str, devices: int, cache: bool):
        env = _env(devices)
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        if cache:
            env.update(JAX_COMPILATION_CACHE_DIR=str(self.cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                       JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
        self.paths[name] = self.tmp / f"{name}.npz"
        self.procs[name] = subprocess.Popen(
            [sys.executable, str(self.script), mode, str(self.paths[name])], env=env,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def get(self, name: str) -> dict:
        if name == "b" and "b" not in self.procs:
            self.get("a")
            self._start("b", "plain", 1, cache=True)
        if name not in self.results:
            out, err = self.procs[name].communicate(timeout=900)
            assert self.procs[name].returncode == 0, err[-4000:]
            with np.load(self.paths[name]) as z:
                self.results[name] = {k: z[k] for k in z.files}
        return self.results[name]

    def close(self):
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    r = _Runs(tmp_path_factory.mktemp("determinism"))
    yield r
    r.close()


@pytest.fixture(scope="module")
def here(request):
    # Start the subprocesses first (they compile while this process does), but only if a
    # test that needs them was selected (``-m "not slow"`` skips them).
    if any(item.get_closest_marker("slow") and item.module is request.module for item in request.session.items):
        request.getfixturevalue("runs")
    return _NS["workload"]()


def _bitwise_equal(a: dict, b: dict) -> list[str]:
    """Names of the arrays that differ in any bit (NaN and -0.0 included)."""
    assert a.keys() == b.keys(), set(a) ^ set(b)
    return [k for k in a if a[k].shape != b[k].shape or a[k].dtype != b[k].dtype
            or a[k].tobytes() != b[k].tobytes()]


def test_same_inputs_twice_in_one_process_are_bit_identical(here):
    again = _NS["workload"]()
    assert _bitwise_equal(here, again) == []
    # The workload exercises the engine (not a crowd standing still).
    assert here["frame.joined"].sum() > 200 and here["frame.dropped"].sum() > 20
    assert here["frame.boundaries"].sum() > 1000 and here["frame.cut"].sum() > 20
    assert len(here["frame.clip"]) == 1200


@pytest.mark.slow
def test_two_subprocesses_are_bit_identical(runs, here):
    a = runs.get("a")
    # A fresh process with its own compile gives the bits of this one (which ran other
    # tests and compiles before).
    assert _bitwise_equal(a, here) == []
    # A second process, running the first one's executable (from the compilation cache).
    assert _bitwise_equal(a, runs.get("b")) == []
    assert any(runs.cache.iterdir())


@pytest.mark.slow
def test_two_devices_equal_one(runs, here):
    two = runs.get("two")
    assert two.keys() == here.keys()
    int_diff, float_err = [], {}
    for k, a in here.items():
        b = two[k]
        assert a.shape == b.shape and a.dtype == b.dtype, k
        if np.issubdtype(a.dtype, np.floating):
            assert np.array_equal(np.isnan(a), np.isnan(b)), k
            float_err[k] = float(np.max(np.abs(np.nan_to_num(a) - np.nan_to_num(b)), initial=0.0))
        elif not np.array_equal(a, b):
            int_diff.append(k)
    assert int_diff == []
    assert max(float_err.values()) <= TOL_SHARD, {k: v for k, v in float_err.items() if v > 0}


# --- flags, not silence ---------------------------------------------------------------------

# test_crowd.py's library and crowd shape (N = 1): in one session both reuse one compile.
STAND_R = cs.make_clip("stand_r", ["RS"], [1.0], cyclic=True)
LATE_L = cs.make_clip("late_l", ["DS", "FL", "DS", "FL", "DS", "FL", "DS", "LS"], [0.1] * 8, cyclic=False)
LIB = cs.ClipLibrary(list(cs.builtin_library().clips) + [STAND_R, LATE_L], capacity=16, max_length=8,
                     neutral="idle")
WALK, RUN, STAND, LATE = (LIB.index(n) for n in ("walk", "run", "stand_r", "late_l"))
A = 4


def _crowd(**kw) -> cs.Crowd:
    return cs.Crowd(LIB, 1, slots=A, window=5, **kw)


def _cmd(crowd, **kw):
    """One character's commands: per-slot lists become ``[1, A]`` arrays."""
    return crowd.commands(**{k: np.asarray(v)[None] for k, v in kw.items()})


def _start(crowd, slot, clip, **kw):
    mask = np.arange(A) == slot
    return _cmd(crowd, start=mask, clip=np.full(A, clip), **kw)


def _finite(fr):
    for name in ("motion_time", "weight", "activation", "neutral", "rate"):
        assert np.isfinite(np.asarray(getattr(fr, name))).all(), name


def test_overflow_is_flagged_for_a_huge_rate_and_a_huge_dt():
    crowd = _crowd()
    state = crowd.init()
    state, fr = crowd.step(state, _start(crowd, 0, RUN, fade_in=np.zeros(A)))
    state, fr = crowd.step(state, None)
    assert not bool(fr.overflow[0])
    # 2 s of character time in one frame: ~11 run elements, at most 8 crossed.
    state, fr = crowd.step(state, None, rate=120.0)
    assert bool(fr.overflow[0]) and int(fr.boundaries[0]) == 8
    _finite(fr)
    # The carried time (~0.6 s, 3-4 run elements) is crossed in the next frame, not dropped.
    state, fr = crowd.step(state, None)
    assert int(fr.boundaries[0]) >= 3 and not bool(fr.overflow[0])
    state, fr = crowd.step(state, None, dt=30.0)
    assert bool(fr.overflow[0]) and int(fr.boundaries[0]) == 8
    assert int(fr.support[0]) != int(cs.Phase.ERR)
    _finite(fr)


def test_dropped_starts_are_flagged():
    crowd = _crowd(max_start_delay=0)
    state = crowd.init()
    state, fr = crowd.step(state, _start(crowd, 0, WALK))
    assert bool(fr.joined[0, 0]) and not np.asarray(fr.dropped).any()
    for _ in range(10):
        state, fr = crowd.step(state, None)
    # Busy slot: dropped at once, the walk keeps playing.
    state, fr = crowd.step(state, _start(crowd, 0, RUN))
    assert bool(fr.dropped[0, 0]) and int(fr.clip[0, 0]) == WALK
    # A right-foot stand cannot join a walk whose window shows a left support: with
    # max_start_delay = 0 it is dropped at its first try.
    state, fr = crowd.step(state, _start(crowd, 1, STAND))
    assert bool(fr.dropped[0, 1]) and int(fr.status[0, 1]) == 0 and not bool(fr.pending[0])
    # With retries it is pending (flagged) until dropped, once.
    crowd.set_params(max_start_delay=3)
    state, fr = crowd.step(state, _start(crowd, 1, STAND))
    assert bool(fr.pending[0]) and not bool(fr.dropped[0, 1])
    drops = 0
    for _ in range(120):
        state, fr = crowd.step(state, None)
        drops += int(fr.dropped[0, 1])
    assert drops == 1 and not bool(fr.pending[0])
    # A stop on a pending request cancels it: a dropped start.
    state, fr = crowd.step(state, _start(crowd, 1, STAND))
    state, fr = crowd.step(state, _cmd(crowd, stop=np.arange(A) == 1))
    assert bool(fr.dropped[0, 1]) and not bool(fr.pending[0])


def test_rule_3_release_is_flagged():
    crowd = _crowd()
    state = crowd.init()
    state, fr = crowd.step(state, _cmd(crowd, start=[True, True, False, False], clip=[LATE, STAND, 0, 0],
                                       priority=[2.0, 1.0, 0.0, 0.0], fade_in=[0.0] * 4,
                                       fade_out=[0.05, 0.2, 0.0, 0.0]))
    assert np.asarray(fr.joined)[0, :2].all()
    released = []
    for _ in range(60):
        state, fr = crowd.step(state, None)
        released.append(bool(fr.released[0]))
        assert int(fr.support[0]) != int(cs.Phase.ERR)
    assert any(released)


@pytest.mark.parametrize("bad,expect", [(0.0, 1e-3), (-2.0, 1e-3), (float("nan"), 1.0), (float("inf"), 1e3)])
def test_rate_that_arrives_bad_inside_jit_is_clamped_and_flagged(bad, expect):
    crowd = _crowd()
    state = crowd.init()
    state, fr = crowd.step(state, _start(crowd, 0, WALK))
    state, fr = crowd.step(state, None, rate=jnp.array([bad], jnp.float32))
    assert bool(fr.rate_clamped[0])
    assert float(fr.rate[0]) == pytest.approx(expect)
    _finite(fr)
    state, fr = crowd.step(state, None, rate=jnp.array([1.0], jnp.float32))
    assert not bool(fr.rate_clamped[0]) and float(fr.rate[0]) == 1.0


def test_min_step_clamp_is_flagged():
    """With ``min_step`` above the walk's double supports (0.117 s) those steps are clamped."""
    crowd = _crowd(min_step=0.2)
    state = crowd.init()
    state, fr = crowd.step(state, _start(crowd, 0, WALK, fade_in=np.zeros(A)))
    clamped = [bool(fr.clamped[0])]
    for _ in range(120):
        state, fr = crowd.step(state, None)
        clamped.append(bool(fr.clamped[0]))
    assert any(clamped)
    # The default min_step (0.02 s) clamps nothing for a walk.
    crowd.set_params(min_step=0.02)
    state = crowd.init()
    state, fr = crowd.step(state, _start(crowd, 0, WALK, fade_in=np.zeros(A)))
    flags = [bool(fr.clamped[0])]
    for _ in range(120):
        state, fr = crowd.step(state, None)
        flags.append(bool(fr.clamped[0]))
    assert not any(flags)


def test_ignored_stop_is_flagged():
    crowd = _crowd()
    state = crowd.init()
    state, fr = crowd.step(state, _cmd(crowd, stop=[False, False, True, False]))  # a free slot
    assert bool(fr.stop_ignored[0])
    state, fr = crowd.step(state, _start(crowd, 0, WALK))
    state, fr = crowd.step(state, _cmd(crowd, stop=[True, False, False, False], stop_fade=[0.5] * 4))
    assert not bool(fr.stop_ignored[0]) and int(fr.status[0, 0]) == 3  # stopping
    state, fr = crowd.step(state, _cmd(crowd, stop=[True, False, False, False]))  # already stopping
    assert bool(fr.stop_ignored[0])


def test_reusing_a_donated_state_is_a_named_error():
    crowd = _crowd()
    old = crowd.init()
    crowd.step(old, None)
    with pytest.raises(ValueError, match="state: .*donated"):
        crowd.step(old, None)
