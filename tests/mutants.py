"""Mutation check of the compiled CPU path: do the tests notice a one-line bug in engine.cc, pose.cc, constraints.cc or ffi.cc?

Each mutant is one line of ``crowdsync/_engine/fast/engine.cc`` (the crowd frame),
``pose.cc`` (the pose stage), ``constraints.cc`` (the constraint stage) or ``ffi.cc`` (the
split over threads) changed (a tie-break, a leave check, a clamp, a sign, a flag, an index,
an off-by-one). For each, this script copies the C++
sources to a temporary folder, applies the change, and runs the guard tests in a fresh
process with ``CROWDSYNC_FAST_SOURCES`` pointing the build at the copy and
``CROWDSYNC_REQUIRE_FAST=1`` (a mutant that does not build fails loudly instead of
skipping). A mutant is *killed* when a guard test fails; the first failing test is
reported. The mutant libraries are built into a temporary cache folder (JAX's compile
cache is kept, so the XLA engine is not recompiled per mutant).

Usage (from the checkout; each mutant costs a C++ build and the guard tests up to their
first failure)::

    python tests/mutants.py                 # every mutant, the default guard
    python tests/mutants.py --list          # the mutants, numbered
    python tests/mutants.py --only 3,7      # some of them
    python tests/mutants.py --tests "tests/test_fast.py tests/test_oracle.py"
    python tests/mutants.py --file pose.cc  # the pose stage's mutants (their guard: POSE_GUARD)
    python tests/mutants.py --file constraints.cc  # the constraint stage's (CONSTRAINTS_GUARD)

This is not a test module (pytest does not collect it): it is the tool that showed the
tests kill every mutant below but two, which are equivalent (marked: they change no value);
each mutant the first guard missed got a test of its own.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
SOURCES = ROOT / "crowdsync" / "_engine" / "fast"
FILES = ("engine.h", "engine.cc", "ffi.cc", "pose.h", "pose.cc", "constraints.h", "constraints.cc")
# The guard, cheapest killers first (pytest -x stops at the first failure): the targeted
# tests, then the C++-only sweep against the reference, then synchronize's timelines on the
# compiled frame (every field against the XLA engine's, and test_oracle's against the
# reference), then the bit-for-bit comparisons of the crowd frame with the XLA engine (which
# compile it once per shape, from JAX's cache when warm).
GUARD = ("tests/test_oracle.py::test_rule_2_ties_go_to_the_lower_slot",
         "tests/test_oracle.py::test_a_leaver_stays_while_its_flight_keeps_row_1_compatible",
         "tests/test_fast_params.py::test_bad_rates_inside_jit_are_clamped_alike",
         "tests/test_oracle.py::test_fast_path_matches_reference_over_parameters",
         "tests/test_synchronize_fast.py", "tests/test_oracle.py",
         "tests/test_fast_lanes.py", "tests/test_fast_engine.py",
         "tests/test_fast_params.py::test_fast_frame_is_the_xla_engine_over_parameters",
         "tests/test_fast_params.py::test_fast_frame_is_the_xla_engine_over_parameters_at_16_slots",
         "tests/test_fast.py")


# The pose stage's guard: its edge cases first (cheap), then the random tables and frames.
POSE_GUARD = ("tests/test_pose_kernel.py::test_edge_cases", "tests/test_pose_kernel.py")
# The constraint stage's guard: its hand-made frames first (cheap), then the whole module.
CONSTRAINTS_GUARD = ("tests/test_constraints_kernel.py::test_edge_cases",
                     "tests/test_constraints_kernel.py::test_a_straight_leg_under_a_turned_lock",
                     "tests/test_constraints_kernel.py")
GUARDS = {"pose.cc": POSE_GUARD, "constraints.cc": CONSTRAINTS_GUARD}
# The posed frame's guard (PosedCrowd: the crowd frame, then cs_posed, against the three calls).
POSED_GUARD = ("tests/test_posed.py",)


@dataclasses.dataclass(frozen=True)
class Mutant:
    what: str  # what the bug is
    old: str  # the text of the line changed (must occur once in the file)
    new: str
    file: str = "engine.cc"
    guard: tuple[str, ...] = ()  # its own guard (default: its file's, GUARDS, else GUARD)


MUTANTS = (
    Mutant("rule 2's foot candidate: last maximum instead of the first (tie-break)",
           "return v > best || (isnan_(v) && !isnan_(best));", "return v >= best || (isnan_(v) && !isnan_(best));"),
    Mutant("leave pass: row 1's compatibility not checked",
           "bool ok = combine_slots(A, ph0, keep0) != ERR && combine_slots(A, ph1, keep1) != ERR;",
           "bool ok = combine_slots(A, ph0, keep0) != ERR;"),
    Mutant("min_step ignored (the clamped flag still set)",
           "  dur = fmax_(dur, x.min_step);", "  dur = fmax_(dur, 0.0f);"),
    Mutant("planning after a leave starts one row late (window off by one)",
           "  for (int j = 2; j < K; ++j) {", "  for (int j = 3; j < K; ++j) {"),
    Mutant("a bad rate clamped to 100 instead of 1000 (wrong clamp)",
           "clip_(rate, 1e-3f, 1e3f)", "clip_(rate, 1e-3f, 1e2f)"),
    Mutant("a stop's fade-out slope positive (sign)",
           "c.slope[i] = instant ? 0.0f : -1.0f / safe_fo;", "c.slope[i] = instant ? 0.0f : 1.0f / safe_fo;"),
    Mutant("the boundary's cut flag lost (missed flag)", "  fl.cut = cut;", "  fl.cut = false;"),
    Mutant("max_start_delay: one retry more than asked (off by one)",
           "(rd >= x.max_start_delay);", "(rd > x.max_start_delay);"),
    Mutant("join_vote ignored at a boundary's joins",
           "bool redo = (!c.voted[0] || idle || x.join_vote) && any_joined;",
           "bool redo = (!c.voted[0] || idle) && any_joined;"),
    Mutant("a step without a vote lasts the default 0.25 s, not idle_step",
           "return *voted ? vd / safe : idle_step;", "return *voted ? vd / safe : 0.25f;"),
    Mutant("tension ignored in the cardinal tangents",
           "float m = (1.0f - tension) * _safe_div(dy, span, span > 0.0f);",
           "float m = _safe_div(dy, span, span > 0.0f);"),
    Mutant("a right foot lifting reported as landing (footstep bit)",
           "(pr && !nr ? RIGHT_LIFTED : 0));", "(pr && !nr ? RIGHT_LANDED : 0));"),
    Mutant("rule 3's priority order: ties to the higher slot",
           "auto lt = [&](int a, int b) { return key[a] < key[b] || (isnan_(key[b]) && !isnan_(key[a])); };",
           "auto lt = [&](int a, int b) { return key[a] <= key[b] || (isnan_(key[b]) && !isnan_(key[a])); };"),
    Mutant("the quiet step taken when a boundary falls exactly at the frame's end",
           "return has_cmd || (dur0 - u <= left);", "return has_cmd || (dur0 - u < left);"),
    # Equivalent (survives by design): _hermite clamps its time to the step's segment as well,
    # so evaluate's clamp changes no finite value (u is never NaN: rates are sanitized); kept.
    Mutant("evaluate reads u past the step's end (no clamp; equivalent: _hermite clamps too)",
           "float u = fmin_(c.u, c.dur[0]);", "float u = c.u;"),
    Mutant("one boundary fewer per frame before overflow",
           "while (cut || (count < MAX_CROSSINGS && c.dur[0] - c.u <= left)) {",
           "while (cut || (count < MAX_CROSSINGS - 1 && c.dur[0] - c.u <= left)) {"),
    Mutant("entry 'same': ties to the largest element",
           "    if (score > best_score) {", "    if (score >= best_score) {"),
    Mutant("rule 3's released flag lost", "rel_out[i] = released[i] && part[i];", "rel_out[i] = false;"),
    Mutant("a stop's fade of 0 taken as 'the action's own'",
           "float fo = cmd.stop_fade[i] >= 0.0f ? cmd.stop_fade[i] : c.fade_out[i];",
           "float fo = cmd.stop_fade[i] > 0.0f ? cmd.stop_fade[i] : c.fade_out[i];"),
    Mutant("the pending queue: the youngest first",
           "while (j > 0 && c.age[i] > c.age[order[j - 1]]) {", "while (j > 0 && c.age[i] < c.age[order[j - 1]]) {"),
    Mutant("the rate_clamped flag lost", "  o.rate_clamped = rate_bad;", "  o.rate_clamped = false;"),
    Mutant("a despawn drops the active slots instead of the pending ones",
           "for (int i = 0; i < d.A; ++i) dropped[i] = c.status[i] == PENDING;",
           "for (int i = 0; i < d.A; ++i) dropped[i] = c.status[i] == ACTIVE;"),
    # Equivalent (survives by design): the wrap's second conditional step (t >= safe) wraps a
    # time equal to the cycle's length that this first step leaves, to the same 0.
    Mutant("the cycle wrap: a time equal to the cycle's length not wrapped (equivalent: the second step wraps it)",
           "float t = neg ? tau + safe : (tau >= safe ? tau - safe : tau);",
           "float t = neg ? tau + safe : (tau > safe ? tau - safe : tau);"),
    Mutant("a step at exactly min_step reported clamped",
           "bool clamped = dur < x.min_step;", "bool clamped = dur <= x.min_step;"),
    # The recording (synchronize's timelines on the compiled frame).
    Mutant("recording: a boundary's offset into the frame lost",
           "o.valid[k] = true; o.offset[k] = offset;", "o.valid[k] = true; o.offset[k] = 0.0f;"),
    Mutant("recording: a join's failed tries not recorded",
           "      c.rec->join_failed[i] = rd;", "      c.rec->join_failed[i] = 0;"),
    Mutant("recording: the planned rows not shifted with the window",
           "r.planned(i, q) = r.planned(i, q + 1), r.plan_cand(i, q) = r.plan_cand(i, q + 1);",
           "r.plan_cand(i, q) = r.plan_cand(i, q + 1);"),
    Mutant("recording: rule 2 recorded as rule 3",
           "    rule = ok2 ? 2 : 3;", "    rule = 3;"),
)


POSE_MUTANTS = tuple(Mutant(what, old, new, "pose.cc") for what, old, new in (
    ("the blend's hemisphere alignment dropped (every sample added with its own sign)",
     "float g = dot < 0.0f ? -wv : wv;", "float g = wv;"),
    ("a clip's two frames get swapped interpolation weights",
     "ws[K + k] = w[k] * f[k];", "ws[K + k] = w[k] * (1.0f - f[k]);"),
    ("the reference sample: the last of equal weights instead of the first (tie-break)",
     "if (ws[s] > ws[best] || (isnan_(ws[s]) && !isnan_(ws[best]))) best = s;",
     "if (ws[s] >= ws[best] || (isnan_(ws[s]) && !isnan_(ws[best]))) best = s;"),
    ("a cyclic clip's wrap subtracted from the speed instead of added (sign)",
     "if (same && dtau < -0.5f * period) dtau = dtau + period;",
     "if (same && dtau < -0.5f * period) dtau = dtau - period;"),
    ("speeds clamped at 100 instead of 10 (wrong clamp)",
     "speed[k] = clip_(same ? dtau / dt : in.rate[c], 0.0f, 10.0f);",
     "speed[k] = clip_(same ? dtau / dt : in.rate[c], 0.0f, 100.0f);"),
    ("a cyclic clip's last frame reads its last frame again instead of wrapping to frame 0",
     "i1 = c0 + 1 >= n ? 0 : c0 + 1;", "i1 = c0 + 1 >= n ? n - 1 : c0 + 1;"),
    ("the rotation of a bone offset: one cross-product term's sign",
     "r[1] = vy + q.w * ty + (q.z * tx - q.x * tz);", "r[1] = vy + q.w * ty + (q.x * tz - q.z * tx);"),
    ("the next heading not wrapped into [-pi, pi)",
     "out.next_heading[c] = mod_(th + turn * dt + kPi, kTwoPi) - kPi;", "out.next_heading[c] = th + turn * dt;"),
    ("the root moves along the heading at the step's end, not its middle",
     "const float mid = th + 0.5f * turn * dt;", "const float mid = th + turn * dt;"),
    ("no weight: the neutral slot gets weight 1 even where the rig has no neutral clip",
     "float fallback = (k == A && has_neutral) ? 1.0f : 0.0f;", "float fallback = (k == A) ? 1.0f : 0.0f;"),
    ("one refinement step fewer (off by one)",
     "for (int it = 0; it < d.refine; ++it) {", "for (int it = 0; it + 1 < d.refine; ++it) {"),
    ("the given heading ignored (the state's used)",
     "const float th = d.given ? in.given_heading[c] : in.heading[c];", "const float th = in.heading[c];"),
    ("an unstarted character's speed taken from its last frame (the started check lost)",
     "same = started && prev_id >= 0;", "same = prev_id >= 0;"),
))
CONSTRAINTS_MUTANTS = tuple(Mutant(what, old, new, "constraints.cc") for what, old, new in (
    ("a straight leg's knee bends towards the blended foot, not the placed one (the hint)",
     "const V3 hint = place(placed_at[s], foot[s][1]) - target[s];", "const V3 hint = foot[s][1] - foot[s][0];"),
    ("the root follows the anchored feet's slide instead of cancelling it (sign)",
     "float ox = s_off[0] - (share0 * slide[0][0] + share1 * slide[1][0]);",
     "float ox = s_off[0] + (share0 * slide[0][0] + share1 * slide[1][0]);"),
    ("a held foot follows while its own foot anchors, not the other one (index)",
     "const bool follow = holding[s] && !landed[s] && (sw[s] >= 1.0f) && anchor[1 - s];",
     "const bool follow = holding[s] && !landed[s] && (sw[s] >= 1.0f) && anchor[s];"),
    ("the lock's weight not clamped at 1 (clamp)",
     "weight[s] = clip_(s_weight[s] + up, 0.0f, 1.0f);", "weight[s] = max_(s_weight[s] + up, 0.0f);"),
    ("a waiting lock keeps the foot where the support first planted it (settle_height)",
     "    if (landed[s] || waiting[s]) {", "    if (landed[s]) {"),
    ("a nearly straight knee's correction does not fade out (knee_straight)",
     "off = off + mul(alt, max_(-dot(off, alt), 0.0f) * fade);", "off = off + mul(alt, max_(-dot(off, alt), 0.0f));"),
))
# The threads' split of a frame (ffi.cc), under the frame's guard.
FFI_MUTANTS = (
    Mutant("the threads' split: each chunk ends one character short (off by one)",
           "      range(n0, std::min(n, n0 + chunk));", "      range(n0, std::min(n, n0 + chunk - 1));", "ffi.cc"),
)
# The pose and the constraints in one call (ffi.cc's cs_posed), under PosedCrowd's tests.
POSED_MUTANTS = (
    Mutant("cs_posed constrains the rotations buffer as positions (index)",
           "? b.in[kPoseArgs + i] : i == kPositions ? b.out[0] : b.in[kPoseArgs + i - 1];",
           "? b.in[kPoseArgs + i] : i == kPositions ? b.out[1] : b.in[kPoseArgs + i - 1];", "ffi.cc", POSED_GUARD),
    Mutant("cs_posed: each block of characters ends one short (off by one)",
           "      const int64_t c1 = std::min(n1, c0 + kPosedBlock);",
           "      const int64_t c1 = std::min(n1, c0 + kPosedBlock - 1);", "ffi.cc", POSED_GUARD),
)
# frame_range's live list and its blocks' dead frames (engine.cc), under the frame's guard.
POPULATION_MUTANTS = (
    Mutant("a spawned dead column not visited (the live list misses the spawns)",
           "const bool visit = s.alive[n] | (cmd.spawn ? cmd.spawn[n] : false) | (cmd.despawn ? cmd.despawn[n] : false);",
           "const bool visit = s.alive[n] | (cmd.despawn ? cmd.despawn[n] : false);"),
    Mutant("a dead column's frame reports clip 0, not -1 (the block's dead frames)",
           "static_cast<T>(std::string_view(#name) == \"clip\" ? -1 : 0)", "static_cast<T>(0)"),
    Mutant("each block's last column neither stepped nor given a frame (off by one)",
           "const int64_t b1 = std::min(n1, b0 + kColumnBlock);", "const int64_t b1 = std::min(n1, b0 + kColumnBlock - 1);"),
)
# Numbered in the order they were written (new groups go last, so a mutant keeps its number).
# The quiet characters' SIMD lanes (engine.cc's quiet_lanes), under the frame's guard.
LANES_MUTANTS = (
    Mutant("lanes: a lone playing slot's level sum follows its NaN priority (the one-slot case lost)",
           "const vi same = v.plays[j] & ((v.priority[j] == v.priority[i]) | (j == i ? alone : splati(0)));",
           "const vi same = v.plays[j] & (v.priority[j] == v.priority[i]);"),
    Mutant("lanes: jnp.maximum of -0 and +0 is -0 (the signed zero rule lost)",
           "r = a == b ? (signbit_v(a) ? b : a) : r;", "r = a == b ? a : r;"),
    Mutant("lanes: an infinite rate is not sanitized (the finite check lost)",
           "v.bad = ~((absbits < 0x7f800000) & (v.rate_in > 0.0f));", "v.bad = ~(v.rate_in > 0.0f);"),
    Mutant("lanes: the TwoSum's error term drops the clock's part",
           "const vf err = (v.u - (t - bp)) + (y - bp);", "const vf err = y - bp;"),
    Mutant("lanes: row 1's present bit read from row 0 (index)",
           "v.present1[i][l] = (p & 2u) ? -1 : 0;", "v.present1[i][l] = (p & 1u) ? -1 : 0;"),
    Mutant("lanes: the last, partial chunk of quiet characters not stepped",
           "  if (nl > 0) quiet_lanes(x, L, d, s, prm, out, idx, nl);", "  if (nl == W) quiet_lanes(x, L, d, s, prm, out, idx, nl);"),
)
MUTANTS = (MUTANTS + POSE_MUTANTS + FFI_MUTANTS + CONSTRAINTS_MUTANTS + POSED_MUTANTS + POPULATION_MUTANTS
           + LANES_MUTANTS)


def line_of(text: str, old: str, file: str = "engine.cc") -> int:
    n = text.count(old)
    if n != 1:
        raise SystemExit(f"mutant text found {n} times in {file} (must be once): {old!r}")
    return text[:text.index(old)].count("\n") + 1


def run(mutant: Mutant, tests: list[str], work: pathlib.Path, timeout: float,
        original: dict[str, str]) -> tuple[str, str, float]:
    """``(verdict, detail, seconds)``: killed / survived / build failed / timeout.
    ``original``: the sources as they were when the run began (edits made meanwhile do not leak in)."""
    src = work / "src"
    shutil.rmtree(src, ignore_errors=True)
    src.mkdir(parents=True)
    for name in FILES:
        (src / name).write_text(original[name])
    text = (src / mutant.file).read_text()
    (src / mutant.file).write_text(text.replace(mutant.old, mutant.new))
    env = dict(os.environ, CROWDSYNC_FAST_SOURCES=str(src), CROWDSYNC_REQUIRE_FAST="1",
               XDG_CACHE_HOME=str(work / "cache"), PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    import jax  # noqa: F401  (the compile cache folder, kept across mutants)
    from crowdsync import _xla
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(_xla.cache_folder()))
    t0 = time.perf_counter()
    for test in tests:  # one process each, in the guard's order, up to the first failure
        try:
            done = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider", test],
                                  env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return "timeout", test, time.perf_counter() - t0
        out = done.stdout + done.stderr
        if "CROWDSYNC_REQUIRE_FAST=1, but the compiled CPU frame is not available" in out:
            return "build failed", out[-600:], time.perf_counter() - t0
        if done.returncode != 0:
            failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", out, re.M)
            return "killed", failed[0] if failed else f"{test}: {out[-300:]}", time.perf_counter() - t0
    return "survived", "", time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--only", default="", help="comma-separated mutant numbers (default: all)")
    ap.add_argument("--tests", default="", help="the guard: pytest node ids, space-separated (default GUARD for "
                    "engine.cc's mutants, POSE_GUARD for pose.cc's, CONSTRAINTS_GUARD for constraints.cc's)")
    ap.add_argument("--file", default="",
                    help="only the mutants of this file (engine.cc, pose.cc, constraints.cc or ffi.cc)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per mutant")
    args = ap.parse_args()
    original = {name: (SOURCES / name).read_text() for name in FILES}
    texts = {f: original[f] for f in ("engine.cc", "pose.cc", "constraints.cc", "ffi.cc")}
    picked = [int(k) for k in args.only.split(",") if k] or list(range(1, len(MUTANTS) + 1))
    picked = [k for k in picked if not args.file or MUTANTS[k - 1].file == args.file]

    def where(m):
        return f"{m.file}:{line_of(texts[m.file], m.old, m.file):<5d}"

    for k in picked:
        m = MUTANTS[k - 1]
        if args.list:
            print(f"{k:2d}  {where(m)} {m.what}\n      - {m.old.strip()}\n      + {m.new.strip()}")
    if args.list:
        return 0
    killed = 0
    with tempfile.TemporaryDirectory(prefix="crowdsync_mutants_") as tmp:
        for k in picked:
            m = MUTANTS[k - 1]
            tests = args.tests.split() or list(m.guard or GUARDS.get(m.file, GUARD))
            verdict, detail, seconds = run(m, tests, pathlib.Path(tmp), args.timeout, original)
            killed += verdict == "killed"
            print(f"{k:2d}  {where(m)} {verdict:12s} {seconds:6.0f} s  {m.what}"
                  f"{'  <- ' + detail.strip() if detail else ''}", flush=True)
    print(f"{killed} of {len(picked)} mutants killed")
    return 0 if killed == len(picked) else 1


if __name__ == "__main__":
    sys.exit(main())
