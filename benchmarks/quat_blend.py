"""Accuracy of the quaternion blend against the exact eigenvector (Markley) average.

For each spread ``s`` (radians), draws ``--sets`` weighted sets of ``K`` rotations
(``K`` uniform in 2..8, Dirichlet(1) weights, every rotation within ``s / 2`` of a random
centre, so all within ``s`` of one another, random signs) and measures the geodesic angle
between :func:`crowdsync._geometry.quat.quat_blend` (``refine`` = 0, 1, 2; in float64 on the
host, and in float32 under ``jax.jit``) and the float64 unit eigenvector of the largest
eigenvalue of ``M = Σ wᵢ qᵢ qᵢᵀ``. Prints the maximum and the 99th percentile.

    python benchmarks/quat_blend.py [--sets 20000] [--seed 0]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from crowdsync._geometry import quat as Q


def random_sets(rng, n, spread, kmax=8):
    k = rng.integers(2, kmax + 1, size=n)
    centre = Q.quat_normalize(rng.normal(size=(n, 1, 4)))
    axis = rng.normal(size=(n, kmax, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    # Uniform in the ball of radius s/2 (angle ∝ cube root): rotations anywhere in it.
    angle = 0.5 * spread * rng.uniform(size=(n, kmax)) ** (1 / 3)
    q = Q.quat_multiply(centre, Q.quat_from_axis_angle(axis, angle))
    q *= rng.choice([-1.0, 1.0], size=(n, kmax, 1))
    w = rng.dirichlet(np.ones(kmax), size=n)
    w = np.where(np.arange(kmax)[None] < k[:, None], w, 0.0)
    return q, w


def markley(q, w):
    m = np.einsum("nk,nki,nkj->nij", w, q, q)
    _, vec = np.linalg.eigh(m)
    return vec[..., -1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="200 sets per spread")
    args = ap.parse_args(argv)
    if args.quick:
        args.sets = 200
    rng = np.random.default_rng(args.seed)
    f32 = {r: jax.jit(lambda q, w, r=r: Q.quat_blend(q, w, refine=r)) for r in (0, 1, 2)}
    print(f"{args.sets} sets per spread, K in 2..8; geodesic error in radians (max / p99)")
    print(f"{'spread':>8} " + " ".join(f"{'refine=' + str(r) + ' f64':>22} {'f32 (jit)':>22}" for r in (0, 1, 2)))
    for spread in (0.1, 0.5, 1.0, 2.0, 3.0):
        q, w = random_sets(rng, args.sets, spread)
        ref = markley(q, w)
        cells = []
        for r in (0, 1, 2):
            e64 = Q.quat_angle(Q.quat_blend(q, w, refine=r), ref)
            e32 = np.asarray(Q.quat_angle(np.asarray(f32[r](jnp.asarray(q, jnp.float32), jnp.asarray(w, jnp.float32)),
                                                     np.float64), ref))
            cells.append(f"{e64.max():10.2e} /{np.quantile(e64, 0.99):9.2e}  {e32.max():10.2e} /{np.quantile(e32, 0.99):9.2e}")
        print(f"{spread:8.2f} " + "  ".join(cells))


if __name__ == "__main__":
    main()
