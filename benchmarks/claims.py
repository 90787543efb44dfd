"""The README's structural figures, printed: state size and the sharded step's collectives.

1. Bytes of crowd state per character (``Crowd.init`` at window 5, float32) for A = 2, 4
   and 8 action slots: the sum of every state leaf's bytes divided by N; and at A = 4 the
   hot part (the fields the quiet step reads, from its jaxpr) and the cold rest.
2. The collectives XLA puts in the compiled crowd step when the character axis is sharded
   over two host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=2``, state
   and commands on ``P("chars")``): counted in the optimized HLO text of
   ``Crowd.step``'s jitted function, with the default compaction buffer and with
   ``buffer=0`` (the plain ``vmap`` of the full step). The two-device part runs in a
   subprocess (the flag must be set before JAX starts).

Usage::

    python benchmarks/claims.py            # both parts (the HLO part compiles twice: ~1 min)
    python benchmarks/claims.py --state    # state sizes only (seconds)
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import subprocess
import sys

COLLECTIVES = ("all-gather", "all-reduce", "reduce-scatter", "all-to-all", "collective-permute")


def state_sizes(slots=(2, 4, 8), window: int = 5, n: int = 8) -> dict:
    import jax

    import crowdsync as cs

    lib = cs.builtin_library()
    out = {}
    for a in slots:
        state = cs.Crowd(lib, n, slots=a, window=window).init()
        out[a] = sum(x.nbytes for x in jax.tree_util.tree_leaves(state)) // n
    return out


def quiet_split(slots: int = 4, window: int = 5) -> dict:
    """Which stored fields the quiet step (no command, no boundary: most characters, most
    frames) reads and writes, read off its jaxpr, and their bytes per character as stored.

    Returns ``{"read": [...], "written": [...], "hot_bytes", "written_bytes", "cold_bytes"}``
    (hot: the fields the quiet step reads, alive included; cold: the others).
    """
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    import crowdsync as cs
    from crowdsync._engine import state as S
    from crowdsync._engine import step as E

    lib = cs.builtin_library()
    crowd = cs.Crowd(lib, 1, slots=slots, window=window)
    one = S.init_state(slots, window, crowd.config.params())
    names = [f.name for f in dataclasses.fields(one) if getattr(one, f.name) is not None]
    step = lambda s: E.quiet_step(s, lib.arrays, crowd.config.params(), crowd.clip_tau0,  # noqa: E731
                                  jnp.float32(1 / 60), jnp.float32(1.0))
    jaxpr = jax.make_jaxpr(step)(one).jaxpr
    ins = jaxpr.invars[:len(names)]
    outs = dict(zip(names, jaxpr.outvars[:len(names)]))  # the new state (the frame's fields follow)
    # Read: used by an equation, or output anywhere but as the field's own new value.
    read = [nm for nm, v in zip(names, ins)
            if any(v is x for eq in jaxpr.eqns for x in eq.invars)
            or any(v is x for i, x in enumerate(jaxpr.outvars) if i >= len(names) or names[i] != nm)]
    written = [nm for nm, v in zip(names, ins) if outs[nm] is not v]
    lay = S.storage_layout(slots, window + 1)
    blocks = cs.Crowd(lib, 1, slots=slots, window=window).init()
    size = {b: np.dtype(getattr(blocks, b).dtype).itemsize for b in S.BLOCKS}
    stored = {nm: w * size[b] for nm, (b, _, w, _) in lay.items()}
    hot = sum(stored[nm] for nm in read) + 1  # + alive
    return dict(read=read, written=written, hot_bytes=hot, written_bytes=sum(stored[nm] for nm in written),
                cold_bytes=sum(stored.values()) + 1 - hot)


def hlo_collectives(n: int = 256, slots: int = 4) -> dict:
    """Counts of each collective op in the compiled sharded step (run with 2 host devices)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import crowdsync as cs
    from crowdsync._engine import crowd as _crowd

    assert len(jax.devices()) == 2, jax.devices()
    mesh = cs.make_mesh()
    lib = cs.builtin_library()
    out = {}
    for label, buffer in (("default buffer", None), ("buffer=0", 0)):
        crowd = cs.Crowd(lib, n, slots=slots, buffer=buffer)
        state = cs.shard_state(crowd.init(), mesh)
        cmds = cs.shard_commands(crowd.commands(), mesh)
        rate = jax.device_put(np.ones(n, np.float32), jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("chars")))
        text = _crowd._crowd_step.lower(lib.arrays, crowd.config.params(), crowd.clip_tau0, state, cmds,
                                        jnp.float32(1 / 60), rate, record=False,
                                        buffer=crowd.buffer).compile().as_text()
        # one match per instruction: the op name before its operand list ("all-reduce(",
        # or "all-reduce-start(" for the async pair, whose "-done" half is not counted)
        ops = collections.Counter(re.findall(r"\b(" + "|".join(COLLECTIVES) + r")(?:-start)?\(", text))
        shapes = re.findall(r"= (\S+) (?:" + "|".join(COLLECTIVES) + r")(?:-start)?\(", text)
        out[f"{label} ({crowd.buffer})"] = {**{k: ops.get(k, 0) for k in COLLECTIVES}, "shapes": shapes}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--state", action="store_true", help="state sizes only")
    ap.add_argument("--quick", action="store_true",
                    help="state sizes only (--state; tests/test_sharding.py holds the sharded step)")
    ap.add_argument("-N", type=int, default=256, help="characters in the HLO part (even)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.state = True
    if args.worker:
        print("RESULT " + json.dumps(hlo_collectives(args.N)))
        return 0
    from crowdsync._xla import machine_line

    print(f"machine: {machine_line()}")
    sizes = state_sizes()
    print("state bytes per character (window 5): " + ", ".join(f"A = {a}: {b}" for a, b in sizes.items()))
    q = quiet_split()
    print(f"A = 4: the quiet step reads {q['hot_bytes']} B per character (hot: {', '.join(q['read'])}, alive) "
          f"and writes {q['written_bytes']} B ({', '.join(q['written'])}); {q['cold_bytes']} B are cold "
          "(touched only at commands and step boundaries)")
    if args.state:
        return 0
    env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip())
    proc = subprocess.run([sys.executable, __file__, "--worker", "-N", str(args.N)], env=env, capture_output=True,
                          text=True, timeout=3600)
    line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULT ")), None)
    if line is None:
        print(proc.stdout, proc.stderr, file=sys.stderr)
        return 1
    print(f"collectives in the compiled Crowd.step, N = {args.N}, A = 4, sharded over 2 host devices:")
    for label, ops in json.loads(line[7:]).items():
        shapes = ops.pop("shapes")
        print(f"  {label}: " + ", ".join(f"{v} {k}" for k, v in ops.items()) + f"; results {' '.join(shapes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
