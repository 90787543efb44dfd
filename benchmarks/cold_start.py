"""Cold start: what a new process waits for, with empty caches and with warm ones.

Each scenario runs in a fresh Python process under ``/usr/bin/time`` (wall and CPU time,
user + system, of the whole process: interpreter, imports, builds, compiles, the work):

- ``import``: ``import crowdsync``;
- ``crowd``: the first ``Crowd`` (N characters, ``backend="auto"``) built and stepped once,
  the compiled CPU frame where it is available (its first use builds the C++ when no
  library was installed with the package);
- ``crowd_xla``: the same with ``backend="xla"`` (the XLA step's compile);
- ``synchronize``: a first :func:`crowdsync.synchronize` of a short walk/run schedule
  (``backend="auto"``), and ``synchronize_xla`` the same on the XLA engine;
- ``compile_xla``: the XLA engine's ``Crowd.step`` (N characters, ``--slots`` slots) lowered
  and compiled apart, ``jax.jit(...).lower(...)`` then ``.compile()``; its path column gives
  the process CPU time (user + system, every thread) of each: tracing and lowering, then
  XLA's compile (with empty caches the figure the compile-time flags of
  ``crowdsync/_xla.py`` are about).

"Empty" runs with a fresh JAX compile cache and a fresh C++ build cache (a fresh install
with nothing compiled yet, except what the package shipped); "warm" runs again with those
caches kept. The machine's load (``uptime``) is printed beside every figure.

    python benchmarks/cold_start.py              # every scenario, 3 rounds (medians)
    python benchmarks/cold_start.py --quick      # one round, N = 100, the compiled path's scenarios
    pip wheel . --no-deps -w dist && unzip -q -d /tmp/cs dist/crowdsync-*.whl
    python benchmarks/cold_start.py --package /tmp/cs   # the installed wheel (its packaged library)
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]

_SCHEDULE = """
sched = [cs.Start(0.0, 0, "walk"), cs.Start(1.0, 1, "run"), cs.Stop(2.0, 0), cs.Stop(3.0, 1),
         cs.Start(3.5, 0, "walk")]
"""
SCENARIOS = {
    "import": "import crowdsync",
    "crowd": "import crowdsync as cs, jax\n"
             "c = cs.Crowd(cs.builtin_library(), {n})\n"
             "s, f = c.step(c.init())\njax.block_until_ready(f)\n"
             "print('fast' if c.fast else 'xla')",
    "crowd_xla": "import crowdsync as cs, jax\n"
                 "c = cs.Crowd(cs.builtin_library(), {n}, backend='xla')\n"
                 "s, f = c.step(c.init())\njax.block_until_ready(f)\nprint('xla')",
    "compile_xla": "import resource, crowdsync as cs, jax, jax.numpy as jnp\n"
                   "from crowdsync._engine import crowd as C\n"
                   "cpu = lambda: sum(resource.getrusage(resource.RUSAGE_SELF)[:2])\n"
                   "lib = cs.builtin_library()\n"
                   "c = cs.Crowd(lib, {n}, slots={a}, backend='xla')\n"
                   "st = c.init()\n"
                   "args = (lib.arrays, c._params(), c.clip_tau0, st, c.no_commands(), "
                   "jnp.float32(1 / 60), c._rate(None))\n"
                   "t0 = cpu()\n"
                   "low = C._crowd_step.lower(*args, record=False, buffer=c.buffer, chunk=c.chunk, fast=False)\n"
                   "t1 = cpu()\nlow.compile()\nt2 = cpu()\n"
                   "print(f'A = {a}: lower {{t1 - t0:.1f}} s, compile {{t2 - t1:.1f}} s of CPU')",
    "synchronize": "import crowdsync as cs\n" + _SCHEDULE +
                   "t = cs.synchronize(cs.builtin_library(), sched, duration=5.0)\nprint(t.num_steps)",
    "synchronize_xla": "import crowdsync as cs\n" + _SCHEDULE +
                       "t = cs.synchronize(cs.builtin_library(), sched, duration=5.0, backend='xla')\n"
                       "print(t.num_steps)",
}


def load() -> str:
    return pathlib.Path("/proc/loadavg").read_text().split()[0]


def run(code: str, env: dict, cwd: pathlib.Path) -> tuple[float, float, str]:
    """``(wall s, CPU s, stdout's last line)`` of ``code`` in a fresh process."""
    with tempfile.NamedTemporaryFile("r", suffix=".time") as tf:
        done = subprocess.run(["/usr/bin/time", "-o", tf.name, "-f", "%e %U %S", sys.executable, "-c", code],
                              env=env, cwd=cwd, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"scenario failed:\n{code}\n{done.stderr[-2000:]}")
        wall, user, sys_ = map(float, tf.read().split()[-3:])
    return wall, user + sys_, done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="one round, N = 100, only import, crowd and synchronize (no XLA compile)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--n", type=int, default=1000, help="characters of the first Crowd")
    ap.add_argument("--slots", type=int, default=4, help="action slots of compile_xla's crowd")
    ap.add_argument("--only", default="", help="comma-separated scenarios (default: all)")
    ap.add_argument("--package", default=str(ROOT),
                    help="the folder crowdsync is imported from (default: this checkout; an unpacked wheel "
                         "to measure an install)")
    args = ap.parse_args()
    rounds, n = (1, 100) if args.quick else (args.rounds, args.n)
    names = [s for s in args.only.split(",") if s] or (["import", "crowd", "synchronize"] if args.quick
                                                         else list(SCENARIOS))
    unknown = sorted(set(names) - set(SCENARIOS))
    if unknown:
        raise SystemExit(f"--only: {unknown[0]!r} is not one of {sorted(SCENARIOS)}")
    package = pathlib.Path(args.package).resolve()
    print(f"cold start: fresh processes, N = {n} for the crowd, {rounds} round(s), medians; "
          f"CPU = user + system of the whole process; crowdsync from {package}")
    results = {(s, c): [] for s in names for c in ("empty", "warm")}
    what = {}
    for _ in range(rounds):  # round-robin: every scenario once per round
        for s in names:
            with tempfile.TemporaryDirectory(prefix="crowdsync_cold_") as tmp:
                env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(pathlib.Path(tmp, "jax")),
                           XDG_CACHE_HOME=str(pathlib.Path(tmp, "xdg")),
                           PYTHONPATH=str(package) + os.pathsep + os.environ.get("PYTHONPATH", ""))
                env.pop("CROWDSYNC_FAST", None)
                for cache in ("empty", "warm"):
                    before = load()
                    wall, cpu, out = run(SCENARIOS[s].format(n=n, a=args.slots), env, package)
                    results[s, cache].append((wall, cpu, before, load()))
                    what[s, cache] = out
    print(f"{'scenario':<16} {'caches':<6} {'wall s':>7} {'CPU s':>7}  load (1 min) before/after  path")
    for (s, cache), rows in results.items():
        wall = statistics.median(r[0] for r in rows)
        cpu = statistics.median(r[1] for r in rows)
        loads = " ".join(f"{r[2]}/{r[3]}" for r in rows)
        print(f"{s:<16} {cache:<6} {wall:7.2f} {cpu:7.2f}  {loads}  {what.get((s, cache), '')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
