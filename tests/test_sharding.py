"""Sharding the character axis (SPEC §8): two devices give the results of one.

The two-device runs happen in a subprocess started with
``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (the flag must be set before JAX
starts its CPU backend, so it cannot be set in this process).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import crowdsync as cs
from crowdsync._engine.shard import make_mesh, shard_commands, shard_state

_SCRIPT = textwrap.dedent(r'''
    import json, sys
    import jax, numpy as np
    import crowdsync as cs
    from crowdsync._engine.shard import make_mesh, shard_commands, shard_state

    assert len(jax.devices()) == 2, jax.devices()
    lib = cs.builtin_library()
    N, A, F = 64, 4, 300
    crowd = cs.Crowd(lib, N, slots=A, window=5)
    rng = np.random.default_rng(5)
    cyclic = np.array([c.cyclic for c in lib.clips])

    def batch(n_frames):
        per = []
        for _ in range(n_frames):
            event = rng.uniform(size=N) < 1 / 40
            slot = rng.integers(A, size=N)
            onehot = (np.arange(A)[None] == slot[:, None]) & event[:, None]
            kind = rng.uniform(size=N)[:, None]
            clip = rng.integers(len(lib), size=(N, A))
            per.append(crowd.commands(
                start=onehot & (kind < 0.65), clip=clip,
                priority=rng.choice([0.0, 1.0, 2.0], size=(N, A)),
                fade_in=rng.choice([0.0, 0.2], size=(N, A)), fade_out=rng.choice([0.0, 0.3], size=(N, A)),
                entry=cyclic[clip] & (rng.uniform(size=(N, A)) < 0.3),
                stop=onehot & (kind >= 0.65), reset=event & (rng.uniform(size=N) < 0.02)))
        return per

    step_cmds = batch(F)
    rate = rng.uniform(0.5, 2.0, N).astype(np.float32)
    to_np = lambda t: jax.tree_util.tree_map(np.asarray, t)
    mesh = make_mesh()

    def go(sharded):
        state = crowd.init()
        if sharded:
            state = shard_state(state, mesh)
        frames = []
        for c in step_cmds:
            if sharded:
                c = shard_commands(c, mesh)
            state, fr = crowd.step(state, c, dt=1 / 60, rate=rate)
            if sharded:
                assert len(fr.clip.sharding.device_set) == 2, fr.clip.sharding
            frames.append(jax.tree_util.tree_map(lambda x: x[None], to_np(fr)))
        if sharded:
            leaves = jax.tree_util.tree_leaves(state)
            assert all(len(x.sharding.device_set) == 2 for x in leaves)
            assert all(x.addressable_shards[0].data.shape[0] == N // 2 for x in leaves)
        return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *frames)

    one = go(False)
    two = go(True)
    report = dict(frames=int(one.clip.shape[0]), int_equal={}, float_err={},
                  joined=int(one.joined.sum()), boundaries=int(one.boundaries.sum()))
    for name, a in one._asdict().items():
        if a is None:
            continue
        b = getattr(two, name)
        if np.issubdtype(a.dtype, np.floating):
            report["float_err"][name] = float(np.max(np.abs(a - b), initial=0.0))
        else:
            report["int_equal"][name] = bool(np.array_equal(a, b))
    # Bad input: a crowd of 63 characters does not split over 2 devices.
    try:
        shard_state(cs.Crowd(lib, 63, slots=A).init(), mesh)
        report["odd_error"] = None
    except ValueError as e:
        report["odd_error"] = str(e)
    print("REPORT " + json.dumps(report))
''')


def _two_device_env():
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = (flags + " --xla_force_host_platform_device_count=2").strip()
    env.pop("JAX_NUM_CPU_DEVICES", None)
    return env


@pytest.mark.slow
def test_two_devices_equal_one():
    """300 frames of random traffic for 64 characters through ``Crowd.step``: sharded
    over two devices against one device, in one subprocess (two compiles, ~40 s)."""
    proc = subprocess.run([sys.executable, "-c", _SCRIPT], env=_two_device_env(),
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [x for x in proc.stdout.splitlines() if x.startswith("REPORT ")][-1]
    rep = json.loads(line[len("REPORT "):])
    assert rep["frames"] == 300
    assert rep["joined"] > 50 and rep["boundaries"] > 1000  # the traffic did something
    assert rep["int_equal"] and all(rep["int_equal"].values()), rep["int_equal"]
    assert rep["float_err"] and max(rep["float_err"].values()) <= 1e-6, rep["float_err"]
    assert rep["odd_error"] is not None and "63" in rep["odd_error"] and "2 devices" in rep["odd_error"]


# --- in this process (one device) -----------------------------------------------------------

def test_mesh_is_auto_over_every_device():
    mesh = make_mesh()
    assert mesh.axis_names == ("chars",) and mesh.shape["chars"] == len(jax.devices())
    assert mesh.axis_types == (jax.sharding.AxisType.Auto,)
    with pytest.raises(ValueError, match="devices"):
        make_mesh([])


def test_shard_places_every_leaf_along_the_character_axis():
    lib = cs.builtin_library()
    crowd = cs.Crowd(lib, 8, slots=2)
    mesh = make_mesh()
    state = shard_state(crowd.init(), mesh)
    for x in jax.tree_util.tree_leaves(state):
        assert isinstance(x.sharding, jax.sharding.NamedSharding)
        assert x.sharding.spec == jax.sharding.PartitionSpec("chars") and x.shape[0] == 8
    cmds = crowd.commands(start=np.ones((8, 2), bool), clip="walk")
    one = shard_commands(cmds, mesh)
    assert one.clip.sharding.spec == jax.sharding.PartitionSpec("chars")
    np.testing.assert_array_equal(np.asarray(one.clip), np.asarray(cmds.clip))
    many = jax.tree_util.tree_map(lambda *xs: np.stack(xs), cmds, cmds, cmds)
    many = shard_commands(many, mesh)
    assert many.start.shape == (3, 8, 2)
    assert many.start.sharding.spec == jax.sharding.PartitionSpec(None, "chars")


def test_shard_rejects_bad_input():
    mesh = make_mesh()
    with pytest.raises(TypeError, match="mesh"):
        shard_state({"a": np.zeros(4)}, "not a mesh")
    with pytest.raises(ValueError, match="commands"):
        shard_commands({"reset": 1}, mesh)
    with pytest.raises(ValueError, match="character axis"):
        shard_state({"a": np.zeros(4), "b": np.zeros(5)}, mesh)
