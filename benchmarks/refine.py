"""refine_warp on the foot-skating suite's crowdsync timelines (issue 5).

Target: :func:`crowdsync.refine_warp` lowers the integral of the squared warp
acceleration ``∫ τ''² dt``, summed over every action of the suite's timelines, by at
least 30 % against the cardinal spline, keeping every knot exact (1e-6) and every warp
monotone.

**Timelines.** The foot-skating suite (``benchmarks/foot_skating.py``: 16 transitions of
real CMU clips × 4 request times, 8 s at 60 fps), crowdsync's timelines in the suite's
default schedule mode (``--mode``: the outgoing clip stopped when the incoming one joins)
and entry rule (``--entry``). Every action of every timeline is one row of knots from
:meth:`crowdsync.Timeline.knots` (step starts and the action's unwrapped motion time
there; a mid-step joiner's first knot at its join), padded to the longest row.

**Refinement.** One batched call of ``refine_warp`` on all rows (float32, the engine's
dtype; ``--x64`` for float64), jitted and compiled apart (``jax.jit(...).lower().compile()``),
then timed after a warm-up as the median of ``--repeats`` runs with ``block_until_ready``.
Twice: with the end tangents fixed at their one-sided secants (the default, as the
real-time warp has them) and with ``optimize_ends=True``.

**Checks.** Knot error: ``cs.hermite_warp(times, taus, valid, tangents, times)`` at the
knots against ``taus`` (knots followed by a zero-length segment are skipped: the warp
jumps there and is right-continuous). Monotonicity: every row sampled densely (``--samples``
points per segment, the knots included) with ``hermite_warp``; a decrease larger than the
float rounding of ``τ`` (8 ulp) or a negative speed is a violation. The refined tangents
are also checked against the Fritsch-Carlson box ``[0, 3 min(δ_{k-1}, δ_k)]``.

**What limits the reduction.** The same integral is minimised exactly in float64
(projected Gauss-Seidel; the objective is a convex quadratic in the tangents):
(a) in the monotone box with the ends fixed (what ``refine_warp`` solves), (b) in the box
with free ends (``optimize_ends=True``), (c) without the box, ends fixed (the clamped
cubic spline), (d) without the box, free ends: the natural cubic spline, which by
Holladay's theorem has the least ``∫ τ''²`` of *every* twice-differentiable function
through the knots. (d) is the floor that the knots themselves force.

    python benchmarks/refine.py [--quick] [--offsets K] [--entry first|best]
        [--mode stop_on_join|stop_at_request|same_support_entry] [--x64] [--out DIR]

Writes ``DIR/refine.json`` (default ``benchmarks/out``).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

if "--x64" in sys.argv:
    os.environ["JAX_ENABLE_X64"] = "1"

import foot_skating as FS  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

import crowdsync as cs  # noqa: E402

TARGET = 0.30
KNOT_TOL = 1e-6
FLAT = 1e-3  # a transition whose cardinal objective is below this (1/s) has no reduction to speak of


# --- timelines -------------------------------------------------------------------------------

def collect(suite, library, clips, offsets: int, entry: str, mode: str):
    """Every action's knots of the suite's crowdsync timelines.

    Returns:
      ``(times float64[B, K], taus float64[B, K], valid bool[B, K], rows)``: ``rows[b]``
      says which transition, request time, slot and clip row ``b`` is.
    """
    per, rows = [], []
    for tr in suite:
        period = clips[tr.a].total if tr.a else clips["stand"].total
        for j in range(offsets):
            t = round(FS.LEAD + j * period / offsets, 4)
            pb, _, _ = FS.crowdsync_playback(library, tr, t, entry, mode)
            tl = pb.timeline
            T, Y, V, S = tl.knots()
            for b in range(T.shape[0]):
                n = int(V[b].sum())
                s = int(np.searchsorted(tl.step_start, T[b, 0] + 1e-9) - 1)  # the step of the first knot
                clip = int(tl.step_clip[s, S[b]])
                per.append((T[b, :n], Y[b, :n]))
                rows.append(dict(transition=tr.name, t=t, slot=int(S[b]), clip=library.clips[clip].name, knots=n))
    k = max(len(t) for t, _ in per)
    B = len(per)
    times, taus, valid = np.zeros((B, k)), np.zeros((B, k)), np.zeros((B, k), bool)
    for b, (t, y) in enumerate(per):
        n = len(t)
        times[b, :n], taus[b, :n], valid[b, :n] = t, y, True
        times[b, n:], taus[b, n:] = t[-1], y[-1]
    return times, taus, valid, rows


# --- the exact optimum (float64, NumPy) ---------------------------------------------------------

def _segments(T, Y, V):
    """Per segment ``[B, K-1]``: length, secant and whether it counts (both knots valid, length > 0)."""
    h = np.diff(T, axis=-1)
    seg = V[:, :-1] & V[:, 1:]
    ok = seg & (h > 0)
    d = np.where(ok, np.diff(Y, axis=-1) / np.where(ok, h, 1.0), 0.0)
    return h, d, seg, ok


def objective(T, Y, V, m):
    """``∫ τ''² dt`` per row of Hermite tangents ``m`` (float64): ``4 (a² + ab + b²) / Δt`` per segment."""
    h, d, _, ok = _segments(T, Y, V)
    a, b = m[:, :-1] - d, m[:, 1:] - d
    return np.sum(np.where(ok, 4 * (a * a + a * b + b * b) / np.where(ok, h, 1.0), 0.0), axis=-1)


def cardinal(T, Y, V):
    """The cardinal (tension 0) tangents in their monotone box, one-sided secants at the ends."""
    _, d, seg, _ = _segments(T, Y, V)
    B, K = T.shape
    left = np.concatenate([np.zeros((B, 1), bool), seg], 1)
    right = np.concatenate([seg, np.zeros((B, 1), bool)], 1)
    dl = np.concatenate([np.zeros((B, 1)), d], 1)
    dr = np.concatenate([d, np.zeros((B, 1))], 1)
    tp = np.concatenate([T[:, :1], T[:, :-1]], 1)
    tn = np.concatenate([T[:, 1:], T[:, -1:]], 1)
    yp = np.concatenate([Y[:, :1], Y[:, :-1]], 1)
    yn = np.concatenate([Y[:, 1:], Y[:, -1:]], 1)
    span = tn - tp
    card = np.where(span > 0, (yn - yp) / np.where(span > 0, span, 1.0), 0.0)
    card = np.clip(card, 0.0, 3 * np.minimum(dl, dr))
    m = np.where(left & right, card, np.where(left, dl, np.where(right, dr, 0.0)))
    return np.where(V, m, 0.0), left, right, dl, dr


def exact(T, Y, V, *, box: bool, ends: bool, sweeps: int = 400):
    """min ``∫ τ''²`` over the tangents by projected Gauss-Seidel, every row at once.

    Args:
      box: keep every free tangent in its Fritsch-Carlson box (monotone warps).
      ends: free the end tangents too (else the one-sided secants).

    Returns:
      ``(tangents float64[B, K], objective float64[B])``. Each sweep solves every knot's
      one-dimensional quadratic exactly (the Hessian is tridiagonal with off-diagonals at
      most half the diagonal, so the iteration contracts by at least 2 per sweep).
    """
    h, d, _, ok = _segments(T, Y, V)
    m, left, right, dl, dr = cardinal(T, Y, V)
    interior = left & right
    free = interior | (ends & (left ^ right))
    upper = np.where(interior, 3 * np.minimum(dl, dr), 3 * (dl + dr))
    B, K = T.shape
    inv = np.where(ok, 1.0 / np.where(ok, h, 1.0), 0.0)  # [B, K-1], 0 for segments that do not count
    zero = np.zeros((B, 1))
    inv_l = np.concatenate([zero, inv], 1)  # segment left of knot j
    inv_r = np.concatenate([inv, zero], 1)
    d_l = np.concatenate([zero, d], 1)
    d_r = np.concatenate([d, zero], 1)
    c2 = 8 * (inv_l + inv_r)
    for _ in range(sweeps):
        for j in range(K):
            mp = m[:, j - 1] if j > 0 else 0.0
            mn = m[:, j + 1] if j + 1 < K else 0.0
            c1 = inv_l[:, j] * (4 * mp - 12 * d_l[:, j]) + inv_r[:, j] * (4 * mn - 12 * d_r[:, j])
            x = np.where(c2[:, j] > 0, -c1 / np.where(c2[:, j] > 0, c2[:, j], 1.0), m[:, j])
            if box:
                x = np.clip(x, 0.0, upper[:, j])
            m[:, j] = np.where(free[:, j], x, m[:, j])
    return m, objective(T, Y, V, m)


# --- checks ----------------------------------------------------------------------------------------

def knot_error(T, Y, V, tangents) -> tuple[float, int]:
    """Largest ``|warp(T_k) - τ_k|`` over the knots (and how many knots were skipped)."""
    at = np.asarray(cs.hermite_warp(T, Y, V, tangents, T), np.float64)
    nxt = np.concatenate([V[:, 1:] & (np.diff(np.asarray(T, np.float64), axis=-1) == 0),
                          np.zeros((T.shape[0], 1), bool)], 1)
    use = np.asarray(V) & ~nxt
    err = np.abs(at - np.asarray(Y, np.float64))[use]
    return float(err.max()) if err.size else 0.0, int((np.asarray(V) & nxt).sum())


def monotonicity(T, Y, V, tangents, samples: int) -> dict:
    """Dense sampling of every row: decreases beyond 8 ulp of τ and negative speeds."""
    Tn = np.asarray(T, np.float64)
    u = np.linspace(0.0, 1.0, samples, endpoint=False)
    t = (Tn[:, :-1, None] + np.diff(Tn, axis=-1)[:, :, None] * u).reshape(T.shape[0], -1)
    t = np.concatenate([t, Tn[:, -1:]], 1)
    live = np.concatenate([np.repeat(np.asarray(V)[:, :-1] & np.asarray(V)[:, 1:], samples, 1),
                           np.zeros((T.shape[0], 1), bool)], 1)
    live[:, 1:] |= live[:, :-1]  # the sample after the last segment's start: the row's end
    tq = t.astype(np.asarray(T).dtype)
    y, v = cs.hermite_warp(T, Y, V, tangents, tq, return_speed=True)
    y, v = np.asarray(y, np.float64), np.asarray(v, np.float64)
    ulp = np.finfo(np.asarray(T).dtype).eps * np.maximum(np.abs(y), 1.0)
    dec = live[:, 1:] & live[:, :-1] & (np.diff(y, axis=-1) < -8 * ulp[:, 1:])
    neg = live & (v < -8 * np.finfo(np.asarray(T).dtype).eps)
    dy = np.where(live[:, 1:] & live[:, :-1], np.diff(y, axis=-1), np.inf)
    return dict(samples=int(live.sum()), decreases=int(dec.sum()), negative_speeds=int(neg.sum()),
                min_step=float(dy.min()), min_speed=float(np.where(live, v, np.inf).min()))


def box_violations(T, Y, V, tangents) -> int:
    """Tangents outside ``[0, 3 min(δ_{k-1}, δ_k)]`` (ends: ``[0, 3δ]``), beyond float rounding."""
    Tn, Yn = np.asarray(T, np.float64), np.asarray(Y, np.float64)
    _, left, right, dl, dr = cardinal(Tn, Yn, np.asarray(V))
    upper = np.where(left & right, 3 * np.minimum(dl, dr), 3 * (dl + dr))
    m = np.asarray(tangents, np.float64)
    tol = 1e-5 * np.maximum(upper, 1.0)
    return int((np.asarray(V) & ((m < -tol) | (m > upper + tol))).sum())


# --- timing -----------------------------------------------------------------------------------------

def timed_refine(T, Y, V, optimize_ends: bool, repeats: int):
    """``refine_warp`` jitted: compile time apart, then the median of ``repeats`` runs."""
    fn = jax.jit(lambda t, y, v: cs.refine_warp(t, y, v, optimize_ends=optimize_ends))
    t0 = time.perf_counter()
    lowered = fn.lower(T, Y, V)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    out = jax.block_until_ready(compiled(T, Y, V))  # warm-up
    runs = []
    for _ in range(repeats):
        t3 = time.perf_counter()
        out = jax.block_until_ready(compiled(T, Y, V))
        runs.append(time.perf_counter() - t3)
    return out, dict(lower_s=t1 - t0, compile_s=t2 - t1, run_s=float(np.median(runs)),
                     run_best_s=float(np.min(runs)), repeats=repeats)


# --- main ------------------------------------------------------------------------------------------

def summarize(name, out, timing, T, Y, V, samples):
    obj = np.asarray(out.objective, np.float64)
    card = np.asarray(out.objective_cardinal, np.float64)
    it = np.asarray(out.iterations)
    err, skipped = knot_error(T, Y, V, out.tangents)
    mono = monotonicity(T, Y, V, out.tangents, samples)
    obj64 = objective(np.asarray(T, np.float64), np.asarray(Y, np.float64), np.asarray(V),
                      np.asarray(out.tangents, np.float64))
    return dict(
        variant=name, objective_cardinal_sum=float(card.sum()), objective_refined_sum=float(obj.sum()),
        reduction=float(1 - obj.sum() / card.sum()) if card.sum() > 0 else 0.0,
        objective_refined_sum_float64=float(obj64.sum()), never_worse=bool(np.all(obj <= card)),
        max_knot_error=err, knots_skipped=skipped, knot_tol=KNOT_TOL, knots_exact=bool(err <= KNOT_TOL),
        monotonicity=mono, monotone=bool(mono["decreases"] == 0 and mono["negative_speeds"] == 0),
        box_violations=box_violations(T, Y, V, out.tangents),
        iterations_median=float(np.median(it)), iterations_max=int(it.max()),
        converged_fraction=float(np.mean(np.asarray(out.converged))), **timing), obj64


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(FS.QUICK)}, one request time each")
    ap.add_argument("--offsets", type=int, default=None, help="request times per transition (default 4; 1 with --quick)")
    ap.add_argument("--only", nargs="+", default=None, help="transitions to run (names)")
    ap.add_argument("--entry", choices=("first", "best"), default="first", help="crowdsync's entry rule")
    ap.add_argument("--mode", choices=FS.VARIANTS, default="stop_on_join",
                    help="how the suite stops a switch's outgoing clip (foot_skating.py; default stop_on_join)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of refine_warp (median)")
    ap.add_argument("--samples", type=int, default=64, help="monotonicity samples per segment")
    ap.add_argument("--sweeps", type=int, default=400, help="Gauss-Seidel sweeps of the exact optimum")
    ap.add_argument("--x64", action="store_true", help="float64 knots and refinement (default float32)")
    ap.add_argument("--mocap", type=pathlib.Path, default=FS.DEFAULT_MOCAP, help="shared mocap folder")
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out", help="output folder")
    args = ap.parse_args(argv)
    offsets = args.offsets if args.offsets is not None else (1 if args.quick else 4)
    if offsets < 1:
        ap.error(f"--offsets: {offsets} must be >= 1")
    for name in ("repeats", "samples", "sweeps"):
        if getattr(args, name) < 1:
            ap.error(f"--{name}: {getattr(args, name)} must be >= 1")
    suite = FS.select(ap, args)

    t0 = time.perf_counter()
    library, clips, _ = FS.load_library(args.mocap, suite)
    T64, Y64, V, rows = collect(suite, library, clips, offsets, args.entry, args.mode)
    t_collect = time.perf_counter() - t0
    dtype = np.float64 if args.x64 else np.float32
    T, Y = T64.astype(dtype), Y64.astype(dtype)
    zero_len = int((V[:, :-1] & V[:, 1:] & (np.diff(T64, axis=-1) <= 0)).sum())

    results, per_row = {}, {}
    for name, ends in (("ends fixed", False), ("optimize_ends", True)):
        out, timing = timed_refine(T, Y, V, ends, args.repeats)
        results[name], per_row[name] = summarize(name, out, timing, T, Y, V, args.samples)

    # What the knots, the box and the ends allow (float64 exact optima of the same integral).
    t1 = time.perf_counter()
    bounds = {}
    for name, box, ends in (("box, ends fixed", True, False), ("box, free ends", True, True),
                            ("no box, ends fixed (clamped spline)", False, False),
                            ("no box, free ends (natural spline)", False, True)):
        _, o = exact(T64, Y64, V, box=box, ends=ends, sweeps=args.sweeps)
        bounds[name] = o
    t_exact = time.perf_counter() - t1
    card64 = objective(T64, Y64, V, cardinal(T64, Y64, V)[0])
    bound_sum = {k: dict(objective_sum=float(v.sum()), reduction=float(1 - v.sum() / card64.sum()))
                 for k, v in bounds.items()}
    gap = {name: float(per_row[name].sum() / bounds[b].sum() - 1)
           for name, b in (("ends fixed", "box, ends fixed"), ("optimize_ends", "box, free ends"))}

    # Where the cardinal objective sits: end segments (a one-sided tangent) vs interior ones.
    _, _, seg, ok = _segments(T64, Y64, V)
    first_seg = np.argmax(seg, axis=1)
    last_seg = seg.shape[1] - 1 - np.argmax(seg[:, ::-1], axis=1)
    h, d, _, _ = _segments(T64, Y64, V)
    m = cardinal(T64, Y64, V)[0]
    a, b = m[:, :-1] - d, m[:, 1:] - d
    per_seg = np.where(ok, 4 * (a * a + a * b + b * b) / np.where(ok, h, 1.0), 0.0)
    idx = np.arange(seg.shape[1])[None, :]
    end_mask = (idx == first_seg[:, None]) | (idx == last_seg[:, None])
    end_share = float(per_seg[end_mask].sum() / per_seg.sum())

    # Per transition.
    names = [t.name for t in suite]
    per_tr = []
    for n in names:
        sel = np.array([r["transition"] == n for r in rows])
        c = float(card64[sel].sum())
        entry = dict(transition=n, rows=int(sel.sum()), objective_cardinal=c)
        for name in results:
            entry[name] = float(per_row[name][sel].sum())
            entry[f"reduction {name}"] = float(1 - per_row[name][sel].sum() / c) if c >= FLAT else None
        for k, v in bounds.items():
            entry[f"reduction {k}"] = float(1 - v[sel].sum() / c) if c >= FLAT else None
        per_tr.append(entry)
    for r, i in zip(rows, range(len(rows))):
        r.update(objective_cardinal=float(card64[i]), refined=float(per_row["ends fixed"][i]),
                 refined_ends=float(per_row["optimize_ends"][i]),
                 natural_spline=float(bounds["no box, free ends (natural spline)"][i]))

    main_r = results["ends fixed"]
    print(f"refine_warp on the foot-skating suite's crowdsync timelines: {len(suite)} transitions x {offsets} "
          f"request times, mode {args.mode}, entry {args.entry!r}; {T.shape[0]} actions (rows) of up to "
          f"{T.shape[1]} knots, {int(V.sum())} knots, {zero_len} zero-length segments; {np.dtype(dtype).name}")
    print(f"{'transition':<18}{'rows':>5}{'cardinal':>10}{'refined':>10}{'-%':>7}{'ends opt':>10}{'-%':>7}"
          f"{'box':>7}{'box+ends':>9}{'clamped':>8}{'natural':>8}   (exact optima: reduction %)")
    for e in per_tr:
        flat = e["objective_cardinal"] < FLAT
        pct = lambda key, w: f"{'n/a' if flat else f'{100 * e[key]:.1f}':>{w}}"  # noqa: E731
        print(f"{e['transition']:<18}{e['rows']:>5}{e['objective_cardinal']:>10.3f}{e['ends fixed']:>10.3f}"
              f"{pct('reduction ends fixed', 7)}{e['optimize_ends']:>10.3f}{pct('reduction optimize_ends', 7)}"
              f"{pct('reduction box, ends fixed', 7)}{pct('reduction box, free ends', 9)}"
              f"{pct('reduction no box, ends fixed (clamped spline)', 8)}"
              f"{pct('reduction no box, free ends (natural spline)', 8)}")
    print(f"(n/a: a cardinal objective below {FLAT:g}: every action at a constant speed, float rounding only)")
    for name, r in results.items():
        print(f"\n{name}: sum of ∫τ''² cardinal {r['objective_cardinal_sum']:.4f} -> refined "
              f"{r['objective_refined_sum']:.4f}: -{100 * r['reduction']:.1f} % (target {100 * TARGET:.0f} %: "
              f"{'met' if r['reduction'] >= TARGET else 'not met'}); gap to the exact optimum {gap[name]:+.2e}")
        mo = r["monotonicity"]
        print(f"  max knot error {r['max_knot_error']:.2e} (tol {KNOT_TOL:g}; {r['knots_skipped']} knots skipped); "
              f"monotone: {r['monotone']} ({mo['samples']} samples, {mo['decreases']} decreases, "
              f"{mo['negative_speeds']} negative speeds, min speed {mo['min_speed']:.4f}); box violations "
              f"{r['box_violations']}; never worse than cardinal: {r['never_worse']}")
        print(f"  iterations median {r['iterations_median']:.0f}, max {r['iterations_max']}, converged "
              f"{100 * r['converged_fraction']:.1f} %; lower {r['lower_s']:.2f} s + compile {r['compile_s']:.2f} s, "
              f"run {1e3 * r['run_s']:.1f} ms (median of {r['repeats']}; best {1e3 * r['run_best_s']:.1f} ms)")
    print("\nexact optima of the same integral (float64): " +
          "; ".join(f"{k} -{100 * v['reduction']:.1f} %" for k, v in bound_sum.items()))
    print(f"end segments (first and last of each row) hold {100 * end_share:.1f} % of the cardinal objective")
    print(f"timelines {t_collect:.1f} s, exact optima {t_exact:.1f} s")

    args.out.mkdir(parents=True, exist_ok=True)
    doc = dict(
        benchmark="refine", target_reduction=TARGET, target_met=bool(main_r["reduction"] >= TARGET),
        target_met_optimize_ends=bool(results["optimize_ends"]["reduction"] >= TARGET),
        suite=names, offsets=offsets, mode=args.mode, entry=args.entry, dtype=np.dtype(dtype).name,
        rows=T.shape[0], max_knots=T.shape[1], knots=int(V.sum()), zero_length_segments=zero_len,
        refine=results, gap_to_exact=gap, exact_optima=bound_sum, cardinal_sum_float64=float(card64.sum()),
        end_segment_share_of_cardinal=end_share, per_transition=per_tr, per_row=rows,
        collect_time_s=t_collect, exact_time_s=t_exact, machine=FS.machine())
    (args.out / "refine.json").write_text(json.dumps(doc, indent=1, default=float))
    print(f"wrote {args.out / 'refine.json'}")
    return doc


if __name__ == "__main__":
    main()
