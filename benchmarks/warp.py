"""Cost of the time warp per frame, and what the offline refinement buys.

Two measurements:

1. ``step_warp``, the per-frame evaluator the crowd engine calls for every character and
   slot: forward (motion time and speed) and forward+backward (gradients w.r.t. knot
   times, motion times, tension and time), for ``N`` characters × ``A`` slots, in the
   characters-first layout ``[N, A, 4]`` and the characters-minor one ``[4, N, A]``
   (``knot_axis=0``), beside the baseline measured in the same run: the engines' usual
   piecewise-linear warp (UE/EMotionFX "fraction between markers"),
   which has no smoothing and whose speed jumps at every knot.
2. ``refine_warp`` on a batch of synthetic timelines (walk→run and run→walk transitions:
   the blend moves step durations from one gait's element durations to the other's while
   the action plays its own elements, plus per-character pace noise): compile time apart,
   run time, and the reduction of ∫τ''² dt against the cardinal spline, with the gap to
   the exact box-constrained optimum (projected Gauss-Seidel in NumPy) on a subset.

Compile time is reported apart (``.lower().compile()``); runs are timed after warm-up with
``block_until_ready``, in interleaved rounds; each figure is the median over rounds of the
per-round median (``best`` is the best round, about what a quiet machine gives).

    python benchmarks/warp.py [--n 1000 10000 100000] [--slots 4] [--rounds 7]
    python benchmarks/warp.py --skip-step --timelines real.npz   # real timelines instead

Writes ``benchmarks/out/warp.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import crowdsync  # noqa: F401  (applies the XLA:CPU flags before JAX starts)
from crowdsync._engine.warp import refine_warp, step_warp

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))  # the float64 reference
from reference import ref_optimum  # noqa: E402

from crowdsync._xla import machine  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent


# ----------------------------------------------------------------------------------------
# Inputs.


def step_inputs(n: int, a: int, seed: int = 0):
    """Four knots per character and slot around the current step, as the engine holds them."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.1, 0.6, (n, a, 3))  # step durations D_{c-1}, D_c, D_{c+1}
    speed = rng.uniform(0.5, 1.5, (n, a, 3))
    knot_t = np.concatenate([np.zeros((n, a, 1)), np.cumsum(d, -1)], -1) - d[..., :1]
    knot_tau = np.concatenate([np.zeros((n, a, 1)), np.cumsum(d * speed, -1)], -1)
    has_prev = rng.random((n, a)) < 0.9
    has_next = rng.random((n, a)) < 0.95
    tension = rng.uniform(0, 0.5, (n, 1))  # per character, broadcast over slots
    u = knot_t[..., 1] + rng.random((n, a)) * d[..., 1]
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return (f32(knot_t), f32(knot_tau), jnp.asarray(has_prev), jnp.asarray(has_next),
            f32(np.broadcast_to(tension, (n, a))), f32(u))


def transitions(b: int, k: int, seed: int = 0):
    """``b`` synthetic timelines of ``k`` knots of one action through a gait transition."""
    rng = np.random.default_rng(seed)
    walk = np.array([0.13, 0.42])  # DS, single support (s)
    run = np.array([0.09, 0.26])  # flight, single support (s)
    T = np.zeros((b, k))
    Y = np.zeros((b, k))
    for i in range(b):
        pace = rng.uniform(0.9, 1.1)
        own, other = (walk, run) if rng.random() < 0.5 else (run, walk)
        # Synchronized steps pair the short elements (double support, flight) of the two
        # gaits, and their single supports, so both patterns start at the same phase.
        shift = rng.integers(2)
        own_d = np.resize(np.roll(own, shift), k - 1) * pace * rng.uniform(0.97, 1.03, k - 1)
        other_d = np.resize(np.roll(other, shift), k - 1) * rng.uniform(0.9, 1.1)
        start, ramp = rng.integers(1, k // 2), rng.integers(1, 6)
        w = np.clip((np.arange(k - 1) - start) / ramp, 0, 1)  # blend weight moving to the other gait
        D = (1 - w) * own_d + w * other_d
        T[i] = np.r_[0.0, np.cumsum(D)] + rng.uniform(0, 10)
        Y[i] = np.r_[0.0, np.cumsum(own_d)]
    return T.astype(np.float32), Y.astype(np.float32), np.ones((b, k), bool)


# ----------------------------------------------------------------------------------------
# Kernels timed.


def linear_warp(knot_t, knot_tau, has_prev, has_next, tension, u):
    """Baseline: piecewise-linear warp on the step (speed = the step's secant)."""
    t1, t2, y1, y2 = knot_t[..., 1], knot_t[..., 2], knot_tau[..., 1], knot_tau[..., 2]
    dt = t2 - t1
    ok = dt > 0
    speed = jnp.where(ok, (y2 - y1) / jnp.where(ok, dt, 1), 0)
    return y1 + speed * (jnp.clip(u, t1, t2) - t1), speed


def hermite_aos(knot_t, knot_tau, has_prev, has_next, tension, u):
    return step_warp(knot_t, knot_tau, has_prev, has_next, tension, u)


def hermite_soa(knot_t, knot_tau, has_prev, has_next, tension, u):
    return step_warp(knot_t, knot_tau, has_prev, has_next, tension, u, knot_axis=0)


def with_backward(fn):
    """Forward + backward: gradients of a weighted sum w.r.t. knots, tension and time."""

    def loss(knot_t, knot_tau, tension, u, has_prev, has_next):
        tau, speed = fn(knot_t, knot_tau, has_prev, has_next, tension, u)
        return jnp.sum(tau) + 0.5 * jnp.sum(speed)

    g = jax.value_and_grad(loss, argnums=(0, 1, 2, 3))
    return lambda kt, ky, hp, hn, k, u: g(kt, ky, k, u, hp, hn)


def compile_timed(fn, args):
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return compiled, t1 - t0, t2 - t1


def interleaved(variants: dict, rounds: int, calls: int) -> dict:
    """Round-robin timing; returns per variant the median and best of per-round medians (s)."""
    per = {name: [] for name in variants}
    for name, (f, args) in variants.items():  # warm-up
        for _ in range(3):
            jax.block_until_ready(f(*args))
    for _ in range(rounds):
        for name, (f, args) in variants.items():
            ts = []
            for _ in range(calls):
                t0 = time.perf_counter()
                jax.block_until_ready(f(*args))
                ts.append(time.perf_counter() - t0)
            per[name].append(float(np.median(ts)))
    return {name: dict(median=float(np.median(v)), best=float(np.min(v))) for name, v in per.items()}


def bench_step(ns, a, rounds, calls):
    rows = []
    for n in ns:
        args = step_inputs(n, a)
        soa = (jnp.moveaxis(args[0], -1, 0), jnp.moveaxis(args[1], -1, 0), *args[2:])
        table = {
            "linear (baseline)": (linear_warp, args),
            "hermite [N,A,4]": (hermite_aos, args),
            "hermite [4,N,A]": (hermite_soa, soa),
            "linear fwd+bwd": (with_backward(linear_warp), args),
            "hermite [N,A,4] fwd+bwd": (with_backward(hermite_aos), args),
            "hermite [4,N,A] fwd+bwd": (with_backward(hermite_soa), soa),
        }
        compiled, compile_s = {}, {}
        for name, (fn, xs) in table.items():
            c, lower_s, comp_s = compile_timed(fn, xs)
            compiled[name] = (c, xs)
            compile_s[name] = dict(lower=lower_s, compile=comp_s)
        # Same answers in both layouts (and the engine's case is what is being timed).
        ref = compiled["hermite [N,A,4]"][0](*args)
        alt = compiled["hermite [4,N,A]"][0](*soa)
        assert all(np.allclose(np.asarray(x), np.asarray(y)) for x, y in zip(ref, alt))
        times = interleaved(compiled, rounds, calls)
        for name in table:
            t = times[name]
            rows.append(dict(n=n, slots=a, variant=name, us_per_call=t["median"] * 1e6, best_us=t["best"] * 1e6,
                             ns_per_slot=t["median"] * 1e9 / (n * a),
                             char_frames_per_s=n / t["median"], **{f"{k}_s": v for k, v in compile_s[name].items()}))
    return rows


def load_timelines(path: pathlib.Path):
    """Real timelines: an ``.npz`` with ``times``, ``taus`` (float[B, K]) and ``valid`` (bool[B, K])."""
    with np.load(path) as z:
        missing = {"times", "taus", "valid"} - set(z.files)
        if missing:
            raise SystemExit(f"{path}: missing arrays {sorted(missing)} (need times, taus, valid)")
        return (z["times"].astype(np.float32), z["taus"].astype(np.float32), z["valid"].astype(bool))


def bench_refine(b, k, subset, repeats, seed, path=None):
    T, Y, V = load_timelines(path) if path is not None else transitions(b, k, seed)
    b, k = T.shape
    t0 = time.perf_counter()
    out = jax.block_until_ready(refine_warp(T, Y, V))  # compile + first run
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(refine_warp(T, Y, V))
        runs.append(time.perf_counter() - t0)
    run = float(np.median(runs))
    obj, card = np.asarray(out.objective, np.float64), np.asarray(out.objective_cardinal, np.float64)
    it = np.asarray(out.iterations)
    # The exact reference handles full rows only (every knot valid, no zero-length step).
    full = [i for i in range(b) if V[i].all() and np.all(np.diff(T[i]) > 0)][:subset]
    ex = np.array([ref_optimum(T[i], Y[i], sweeps=500)[0] for i in full])
    ok = ex > 0
    gap = (obj[full][ok] - ex[ok]) / ex[ok] if ok.any() else np.zeros(1)
    return dict(
        timelines=b, knots=k, compile_and_first_run_s=first, run_s=run, us_per_timeline=run / b * 1e6,
        objective_cardinal_sum=float(card.sum()), objective_refined_sum=float(obj.sum()),
        reduction_of_sum=float(1 - obj.sum() / card.sum()),
        reduction_median_per_timeline=float(np.median(1 - obj / card)),
        iterations_median=float(np.median(it)), iterations_max=int(it.max()),
        converged_fraction=float(np.mean(np.asarray(out.converged))),
        never_worse=bool(np.all(obj <= card)),
        source=str(path) if path is not None else "synthetic gait transitions",
        exact_subset=len(ex), gap_to_exact_sum=float(obj[full].sum() / max(ex.sum(), 1e-30) - 1),
        gap_to_exact_max=float(gap.max()),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1000, 10000, 100000], help="characters")
    ap.add_argument("--slots", type=int, default=4, help="action slots per character")
    ap.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds")
    ap.add_argument("--calls", type=int, default=20, help="calls per variant per round")
    ap.add_argument("--refine-timelines", type=int, default=2000)
    ap.add_argument("--refine-knots", type=int, default=16)
    ap.add_argument("--refine-exact", type=int, default=200, help="timelines checked against the exact optimum")
    ap.add_argument("--refine-repeats", type=int, default=3)
    ap.add_argument("--timelines", type=pathlib.Path, default=None,
                    help="refine these timelines instead (.npz with times, taus, valid of shape [B, K])")
    ap.add_argument("--skip-step", action="store_true", help="only run the refinement part")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true",
                    help="N = 1000, 2 rounds of 3 calls; refinement of 64 timelines, 8 checked exactly, once")
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out" / "warp.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.rounds, args.calls = [1000], 2, 3
        args.refine_timelines, args.refine_exact, args.refine_repeats = 64, 8, 1

    info = machine()
    print(f"machine: {info['cpu']}, {info['cores']} cores, jax {info['jax']} ({info['backend']})")
    step_rows = [] if args.skip_step else bench_step(args.n, args.slots, args.rounds, args.calls)
    if step_rows:
        print(f"\nstep_warp, {args.slots} slots per character (median of {args.rounds} rounds; best in brackets)")
        print(f"{'N':>7} {'variant':<26} {'µs/call':>16} {'ns/slot':>8} {'chars·frames/s':>15} {'compile s':>9}")
    for r in step_rows:
        print(f"{r['n']:>7} {r['variant']:<26} {r['us_per_call']:>8.1f} [{r['best_us']:>6.1f}] "
              f"{r['ns_per_slot']:>8.2f} {r['char_frames_per_s']:>15.3g} {r['compile_s']:>9.3f}")

    ref = bench_refine(args.refine_timelines, args.refine_knots, args.refine_exact, args.refine_repeats, args.seed,
                       args.timelines)
    print(f"\nrefine_warp on {ref['timelines']} timelines of {ref['knots']} knots ({ref['source']})")
    print(f"  compile + first run {ref['compile_and_first_run_s']:.2f} s; run {ref['run_s']:.3f} s "
          f"({ref['us_per_timeline']:.0f} µs per timeline)")
    print(f"  ∫τ''² summed: cardinal {ref['objective_cardinal_sum']:.4g} → refined {ref['objective_refined_sum']:.4g} "
          f"(−{100 * ref['reduction_of_sum']:.1f} %; median per timeline −{100 * ref['reduction_median_per_timeline']:.1f} %)")
    print(f"  iterations median {ref['iterations_median']:.0f}, max {ref['iterations_max']}; "
          f"converged {100 * ref['converged_fraction']:.1f} %; never worse than cardinal: {ref['never_worse']}")
    print(f"  gap to the exact optimum on {ref['exact_subset']} timelines: sum {ref['gap_to_exact_sum']:.2e}, "
          f"worst {ref['gap_to_exact_max']:.2e}")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = dict(machine=info, args={k: (str(v) if isinstance(v, pathlib.Path) else v) for k, v in vars(args).items()},
                   step_warp=step_rows, refine_warp=ref)
    args.out.write_text(json.dumps(payload, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
