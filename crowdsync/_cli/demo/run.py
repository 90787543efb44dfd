"""``crowdsync demo``: run the crowd, pose a sample both ways, measure, write the report.

:func:`run_demo` drives the steps of the other modules of this folder; :func:`summary` is
the text the command prints.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time

import jax
import numpy as np

from ..._engine import fast as _fast
from ..._engine.algebra import Phase
from ..._engine.naive import naive_times
from ...pose import CONSTRAINED, compare_locks, lock_table, make_leg_joints, skating_ratio, sliding_speed
from .clips import builtin_demo_clips, user_demo_clips
from .page import write_html
from .posing import (
    Version,
    blended_support,
    cycle_lengths,
    incompatible_frames,
    motion_speed,
    phases_at,
    pose_characters,
)
from .progress import ENGINES, FIRST_COMPILE_S, Progress, cache_note, finite, machine, say, stats
from .report import write_report
from .traffic import DEMO_SLOTS, demo_crowd


@dataclasses.dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` measured (``metrics`` is what ``metrics.json`` holds)."""

    metrics: dict
    out: pathlib.Path | None
    files: tuple[str, ...]


def run_demo(*, characters: int = 1000, seconds: float = 10.0, fps: float = 60.0, seed: int = 0,
             clips_dir=None, out="crowdsync-report", sample: int = 32, preview: int = 3,
             preview_seconds: float = 4.0, progress: bool = True, report: bool = True) -> DemoResult:
    """Runs the demo crowd and writes its report (the package docstring says what it does).

    Args:
      characters: ``N`` (>= 1).
      seconds: simulated seconds (> 0).
      fps: frame rate (> 0).
      seed: seed of the random traffic and sizes.
      clips_dir: a folder of BVH files to use instead of the built-in clips.
      out: the report folder (created; existing report files are overwritten).
      sample: how many characters are posed and measured for foot skating.
      preview: characters side by side in ``preview.gif`` (0: no GIF).
      preview_seconds: length of the GIF.
      progress: show a progress bar on stderr.
      report: write the report folder (else only measure).

    Returns:
      :class:`DemoResult`.

    Raises:
      ValueError, TypeError: bad arguments; crowdsync.motion.MotionFileError: a bad BVH file.
    """
    from ..._engine import validate as V

    n = V.check_int("--crowd", characters, minimum=1)
    seconds = V.check_float("--seconds", seconds, positive=True)
    fps = V.check_float("--fps", fps, positive=True)
    seed = V.check_int("--seed", seed)
    sample = V.check_int("--sample", sample, minimum=1)
    preview = V.check_int("--preview", preview, minimum=0)
    clips = builtin_demo_clips() if clips_dir is None else user_demo_clips(clips_dir)
    lib = clips.library
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        # Cache the small kernels too: posing, the constraint stage and the crowd's set-up
        # compile about 60 programs of well under a second each (JAX caches only those
        # over 1 s by default), which a warm run would otherwise compile again.
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    frames = max(1, int(round(seconds * fps)))
    dt = 1.0 / fps
    slots = DEMO_SLOTS
    crowd, sample_idx, scale, traffic = demo_crowd(clips, n, fps, seed, sample)

    if crowd.fast:
        where = ("installed with the package" if _fast.packaged_path().exists() else
                 f"built once per machine, about {FIRST_COMPILE_S['fast']} s, in {_fast.cache_folder()}")
        say(f"preparing the crowd step for {n:,} characters: the compiled CPU frame ({where})", progress)
    else:
        say(f"compiling the crowd step for {n:,} characters (first run: about "
            f"{FIRST_COMPILE_S['crowd']} s on an idle 2-core machine, more when it is busy; "
            f"{cache_note()})", progress)
    t0 = time.perf_counter()
    warm, fr = crowd.step(crowd.init(), None, dt)
    jax.block_until_ready(fr)
    compile_s = time.perf_counter() - t0
    del warm, fr
    say(f"  ready in {compile_s:.1f} s; running {frames} frames", progress)

    state = crowd.init()
    status = np.zeros((n, slots), np.int8)
    s_clip = np.zeros((len(sample_idx), frames, slots), np.int32)
    s_tau = np.zeros((len(sample_idx), frames, slots), np.float32)
    s_w = np.zeros((len(sample_idx), frames, slots), np.float32)
    s_neutral = np.zeros((len(sample_idx), frames), np.float32)
    s_req = np.full((len(sample_idx), frames, slots), -1, np.int64)
    s_sup = np.zeros((len(sample_idx), frames), np.int8)
    step_ms = np.zeros(frames)
    counts = dict(joins=0, dropped_starts=0, releases=0, clamps=0, overflows=0, stops_ignored=0,
                  rate_clamped=0, pending_character_frames=0)
    delays = []
    bar = Progress(frames, "crowd", enabled=progress)
    joined = None
    for k in range(frames):
        kw = traffic.frame(k, status, joined)
        cmds = crowd.commands(**kw) if kw is not None else None
        t0 = time.perf_counter()
        state, fr = crowd.step(state, cmds, dt)
        jax.block_until_ready(fr)
        step_ms[k] = 1e3 * (time.perf_counter() - t0)
        (status, joined, dropped, released, clamped, overflow, ignored, rclamp, pending,
         clip, tau, w, neu, sup) = jax.device_get(
            (fr.status, fr.joined, fr.dropped, fr.released, fr.clamped, fr.overflow,
             fr.stop_ignored, fr.rate_clamped, fr.pending, fr.clip, fr.motion_time, fr.weight,
             fr.neutral, fr.support))
        j = joined & (traffic.issued >= 0)
        delays.extend(((k - traffic.issued[j]) * dt).tolist())
        s_req[:, k] = np.where(j[sample_idx], traffic.issued[sample_idx], -1)
        traffic.issued[j | dropped] = -1
        counts["joins"] += int(joined.sum())
        counts["dropped_starts"] += int(dropped.sum())
        counts["releases"] += int(released.sum())
        counts["clamps"] += int(clamped.sum())
        counts["overflows"] += int(overflow.sum())
        counts["stops_ignored"] += int(ignored.sum())
        counts["rate_clamped"] += int(rclamp.sum())
        counts["pending_character_frames"] += int(pending.sum())
        s_clip[:, k] = clip[sample_idx]
        s_tau[:, k] = tau[sample_idx]
        s_w[:, k] = w[sample_idx]
        s_neutral[:, k] = neu[sample_idx]
        s_sup[:, k] = sup[sample_idx]
        bar.update(k + 1)
    bar.close()
    counts.update(starts=traffic.starts, stops=traffic.stops, events_without_free_slot=traffic.no_slot)

    say(f"posing {len(sample_idx)} sampled characters both ways (first run: about "
        f"{FIRST_COMPILE_S['pose']} s to compile)", progress)
    t0 = time.perf_counter()
    sc = scale[sample_idx]
    pos_s, root_s, head_s = pose_characters(clips, s_clip, s_tau, s_w, s_neutral, dt, sc)
    pos_n, root_n, head_n = pose_characters(clips, s_clip, s_tau, s_w, s_neutral, dt, sc, naive=True,
                                            requested=s_req)
    feet = clips.feet
    sk_s = skating_ratio(pos_s, fps, feet, floor=clips.floor)
    sk_n = skating_ratio(pos_n, fps, feet, floor=clips.floor)
    sl_s = sliding_speed(pos_s, fps, feet, floor=clips.floor)
    sl_n = sliding_speed(pos_n, fps, feet, floor=clips.floor)
    t_naive = naive_times(s_clip, dt, requested=s_req)
    bad_s = incompatible_frames(lib, s_clip, s_tau, s_w)
    sup_n = blended_support(lib, s_clip, t_naive, s_w)
    bad_n = sup_n == int(Phase.ERR)
    pose_s = time.perf_counter() - t0
    say(f"  posed in {pose_s:.1f} s", progress)

    say("support constraints: synchronized with the lock its support drives, naive with the lock "
        f"contacts detected on its pose drive (first run: about {FIRST_COMPILE_S['constraints']} s to "
        "compile)", progress)
    t0 = time.perf_counter()
    locks = compare_locks(pos_s, s_sup, pos_n, make_leg_joints(feet, clips.parents), dt=dt, scale=sc,
                          feet=feet)
    con_s, con_n = locks["synchronized"]["lock"]["positions"], locks["naive"]["lock"]["positions"]
    sk_cs = skating_ratio(con_s, fps, feet, floor=clips.floor)
    sk_cn = skating_ratio(con_n, fps, feet, floor=clips.floor)
    constraints_s = time.perf_counter() - t0
    say(f"  constrained in {constraints_s:.1f} s", progress)

    run_ms = step_ms[1:] if frames > 1 else step_ms
    metrics = {
        "characters": n, "seconds": seconds, "fps": fps, "frames": frames, "seed": seed,
        "slots": slots, "clips": list(lib.names), "source": clips.source, "machine": machine(),
        "compile_s": compile_s, "engine": ENGINES[crowd.fast],
        "ms_per_frame": {"median": float(np.median(run_ms)), "mean": float(run_ms.mean()),
                         "p90": float(np.percentile(run_ms, 90)), "min": float(run_ms.min())},
        "character_frames_per_s": float(n / (np.median(run_ms) / 1e3)),
        "skating": {
            "sample_characters": len(sample_idx), "metric_fps": sk_s.fps,
            "floor": "y = 0" if clips.floor is not None else "each character's lowest foot",
            "sync": {"ratio_mean": float(sk_s.ratio.mean()), "ratio_max": float(sk_s.ratio.max()),
                     "sliding_cm_s": float(np.nanmean(sl_s.speed)) if np.isfinite(sl_s.speed).any() else 0.0},
            "naive": {"ratio_mean": float(sk_n.ratio.mean()), "ratio_max": float(sk_n.ratio.max()),
                      "sliding_cm_s": float(np.nanmean(sl_n.speed)) if np.isfinite(sl_n.speed).any() else 0.0},
        },
        "constraints": lock_table(locks),
        "incompatible_blend_frames": {
            "sync": float(bad_s.mean()), "naive": float(bad_n.mean()),
            "what": "share of sampled character-frames whose weighted clips show phases "
                    "combining to ERR (one clip on the right foot, another on the left)"},
        "start_delay_s": stats(delays),
        "counts": counts,
        "pose_s": pose_s,
        "constraints_s": constraints_s,
    }
    files: list[str] = []
    out_path = None
    if report:
        out_path = pathlib.Path(out)
        out_path.mkdir(parents=True, exist_ok=True)
        say(f"writing the report in {out_path}: plots, then preview.gif", progress)
        t0 = time.perf_counter()
        cycles = cycle_lengths(clips.rig)
        sp_s = motion_speed(s_clip, s_tau, cycles, dt)
        sp_n = np.ones_like(sp_s)
        ph_s = phases_at(lib, s_clip, s_tau)
        ph_n = phases_at(lib, s_clip, t_naive)
        sup_s = s_sup.astype(np.int64)
        # The versions compared, in drawing order (each plot takes this mapping).
        versions = {
            "synchronized": Version(pos_s, root_s, head_s, sk_s.ratio, s_tau, ph_s, sup_s, sp_s, s_clip, s_w),
            "naive crossfade": Version(pos_n, root_n, head_n, sk_n.ratio, t_naive, ph_n, sup_n, sp_n,
                                       s_clip, s_w),
            "synchronized + support lock": Version(con_s, moved_root(root_s, pos_s, con_s), head_s,
                                                   sk_cs.ratio, s_tau, ph_s, sup_s, sp_s, s_clip, s_w),
            "naive + contact lock": Version(con_n, moved_root(root_n, pos_n, con_n), head_n, sk_cn.ratio,
                                            t_naive, ph_n, sup_n, sp_n, s_clip, s_w),
        }
        files = write_report(out_path, clips, metrics, sample_idx, versions, s_req, np.asarray(delays), fps,
                             seconds, preview, preview_seconds, progress)
        say(f"  written in {time.perf_counter() - t0:.1f} s", progress)
    metrics = finite(metrics)
    if report:
        (out_path / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        files = ["metrics.json"] + files
        write_html(out_path, metrics, files)
        files = ["index.html"] + files
    return DemoResult(metrics=metrics, out=out_path, files=tuple(files))


def moved_root(root, raw, constrained):
    """The root on the floor after the constraint stage moved the pose (``float32[S, F, 2]``)."""
    return root + (constrained[:, :, 0] - raw[:, :, 0])[..., [0, 2]]


def summary(metrics: dict) -> str:
    """The demo's printed summary."""
    m = metrics
    sk = m["skating"]
    d = m["start_delay_s"]
    c = m["counts"]
    ms = m["ms_per_frame"]
    lines = [
        f"crowdsync demo: {m['characters']} characters, {m['frames']} frames at {m['fps']:g} fps "
        f"({m['seconds']:g} s), {m['source']}",
        f"  crowd step      {ms['median']:.2f} ms per frame (median; p90 {ms['p90']:.2f}, "
        f"min {ms['min']:.2f}); compile {m['compile_s']:.1f} s apart; {m.get('engine', ENGINES[False])}",
        f"                  {m['character_frames_per_s']:,.0f} character-frames per second",
        f"  foot skating    on {sk['sample_characters']} characters, GMD ratio at {sk['metric_fps']:g} fps, "
        f"feet measured above {sk['floor']}",
        f"                  synchronized    ratio {sk['sync']['ratio_mean']:.4f}  "
        f"sliding {sk['sync']['sliding_cm_s']:.2f} cm/s",
        f"                  naive crossfade ratio {sk['naive']['ratio_mean']:.4f}  "
        f"sliding {sk['naive']['sliding_cm_s']:.2f} cm/s",
        "  constraints     GMD ratio at y = 0 | at the lowest toe, planted-foot slide, pops at release",
        *(_constraint_line(label, metrics["constraints"][label]) for _, _, label in CONSTRAINED),
        f"  incompatible    blends of RS with LS: synchronized {100 * m['incompatible_blend_frames']['sync']:.2f} % "
        f"of frames, naive {100 * m['incompatible_blend_frames']['naive']:.2f} %",
        *_mechanism_lines(m),
        f"  start delays    median {d['median']:.3f} s, p95 {d['p95']:.3f} s, max {d['max']:.3f} s "
        f"({d['count']} joins)",
        f"  commands        {c['starts']} starts, {c['stops']} stops; dropped starts {c['dropped_starts']}, "
        f"releases {c['releases']}, clamps {c['clamps']}, overflows {c['overflows']}",
    ]
    return "\n".join(lines)


def _mechanism_lines(m: dict) -> list[str]:
    tl = m.get("timeline")
    if not tl:
        return []
    return [f"  the report      {tl['shows']}"]


def _constraint_line(label: str, row: dict) -> str:
    line = (f"    {label:<28} {row['ratio_y0']:.4f} | {row['ratio_window']:.4f}  "
            f"slide {row['slide_cm_s']:.2f} cm/s")
    if "pops" in row:
        line += (f"  pops {row['pops']} of {row['releases']} releases (gap p95 "
                 f"{100 * row['release_gap_p95_m']:.1f} cm)")
    return line

