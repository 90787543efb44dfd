"""The report's plots: the mechanism on one character, the feet, skating and delays."""

from __future__ import annotations

import time

import numpy as np

from ..._engine.algebra import Phase
from ..._engine.timeline import Start
from .mechanism import find_mechanism, most_bent_slot, representative
from .preview import write_gif


def write_report(out, clips, metrics, traffic, sample_idx, s_clip, s_w, versions, delays,
                 frames, fps, seconds, preview, preview_seconds, progress):
    import matplotlib.pyplot as plt

    from ... import plot as cp

    files = []
    lib = clips.library
    names = list(versions)
    naive = versions[names[1]]
    n_s = len(sample_idx)
    conflict = naive.support == int(Phase.ERR)

    # 1. The mechanism: one character where a hold, a delayed start and a naive conflict met.
    found = find_mechanism(lib, traffic, sample_idx, conflict, seconds, fps, traffic.a)
    if found is not None:
        i, tl, moment, shows = found
        who = int(sample_idx[i])
        f = min(frames, tl.weight.shape[0])
        lo = 0.0 if moment is None else max(0.0, moment - 1.5)
        hi = min(seconds, lo + 4.0)
        lo = max(0.0, hi - 4.0)
        held = np.asarray(tl.step_held) & ~np.asarray(tl.step_released)
        seen = [k for k, v in (("a hold", shows["hold"]), ("a delayed start", shows["delayed_start"]),
                               ("a naive-crossfade conflict", shows["naive_conflict"])) if v]
        missing = [k for k, v in (("hold", shows["hold"]), ("delayed start", shows["delayed_start"]),
                                  ("naive conflict", shows["naive_conflict"])) if not v]
        why = (f"chosen among {shows['replayed_characters']} sampled characters for showing "
               + (" and ".join(seen) if seen else "the most") + " within a second"
               + (f"; none of them had a {' or '.join(missing)} there" if missing else ""))
        if not shows["hold"]:
            why += (f" (no element was held in any of the {shows['replayed_characters']}: a start "
                    "joins only where the whole planned window stays compatible, and the built-in "
                    "cycles then stay in step, so here synchronization works by delaying starts "
                    "and by the step durations it shares)")
        metrics["timeline"] = {
            "character": who, "commands": len(traffic.log[who]), "steps": tl.num_steps,
            "held_elements": int(held.sum()),
            "delayed_starts": int(sum(1 for r in tl.commands if isinstance(r.command, Start)
                                      and r.delay is not None and r.delay > 1e-6)),
            "moment_s": moment, "window_s": [lo, hi], "shows": shows, "chosen_because": why,
            "max_weight_difference_vs_crowd": float(np.abs(tl.weight[:f] - s_w[i, :f]).max()) if f else 0.0,
        }
        compare = {label: np.asarray(v.support[i][:len(tl.frame_time)])
                   for label, v in versions.items() if v.support is not None}
        import textwrap

        fig = cp.plot_timeline(tl, compare=compare, title="\n".join(
            [f"character {who}: support-phase timeline ({int(held.sum())} held elements),",
             "with the support a naive crossfade of the same clips and weights would blend"]
            + textwrap.wrap(why, 115)))
        ax = fig.axes[0]
        ax.title.set_fontsize(9)
        ax.axvspan(lo, hi, color="#fee391", alpha=0.35, zorder=0, lw=0)
        fig.savefig(out / "timeline.png", dpi=90)
        plt.close(fig)
        files.append("timeline.png")
        # The warp of the slot that held (else the busiest), over the window.
        slot = None
        if moment is not None:
            k = int(np.argmin(np.abs(np.asarray(tl.step_start) - moment)))
            if held[k].any():
                slot = int(np.flatnonzero(held[k])[0])
        if slot is None:
            slot = most_bent_slot(tl, lib, lo, hi)
        fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 7), sharex=True, constrained_layout=True)
        cp.plot_warp(tl, slot, library=lib, ax=(a0, a1),
                     title=f"character {who}, slot {slot}: time warp, {lo:.1f}-{hi:.1f} s "
                           "(the window shaded in the timeline)")
        for axx in (a0, a1):
            axx.set_xlim(lo, hi)
        shown = []
        for ln in a0.get_lines():
            x, y = (np.asarray(v, np.float64) for v in ln.get_data())
            if x.size == y.size and x.size:
                shown.append(y[(x >= lo) & (x <= hi)])
        shown = np.concatenate(shown) if shown else np.zeros(0)
        if shown.size:
            a0.set_ylim(float(shown.min()) - 0.1, float(shown.max()) + 0.1)
        fig.savefig(out / "warp.png", dpi=90)
        plt.close(fig)
        files.append("warp.png")
        # Feet traced on the floor from above over the same window, every version side by side.
        k0, k1 = int(round(lo * fps)), int(round(hi * fps))
        fig = cp.plot_footprints({label: v.positions[i] for label, v in versions.items()}, fps,
                                 clips.feet, floor=clips.floor, frames=(k0, k1),
                                 title=f"character {who}, {lo:.1f}-{hi:.1f} s: feet on the floor, "
                                       "seen from above")
        fig.savefig(out / "footprints.png", dpi=90)
        plt.close(fig)
        files.append("footprints.png")

    # 2. A representative character's feet: the median of the sample for the skating gain
    # of the constrained pair when there is one (naive + contact lock minus synchronized +
    # support lock), else of the raw pair.
    a, b = (names[2], names[3]) if len(names) >= 4 else (names[0], names[1])
    gain = versions[b].ratio - versions[a].ratio
    (i, _), = representative(gain, 1)
    rule = (f"the median of the {n_s} sampled characters for {b} minus {a} "
            "skating ratio (not a best case)")
    fig = cp.plot_feet({label: v.positions[i] for label, v in versions.items()}, fps=fps,
                       feet=clips.feet, floor=clips.floor)
    fig.suptitle(f"character {int(sample_idx[i])}: {rule}", fontsize="medium")
    fig.savefig(out / "feet.png", dpi=90)
    plt.close(fig)
    files.append("feet.png")
    metrics["feet_character"] = int(sample_idx[i])
    metrics["feet_character_rule"] = rule
    # 3. Skating ratio of every sampled character, every version.
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    order = np.argsort(naive.ratio, kind="stable")
    x = np.arange(len(order))
    width = 0.8 / len(versions)
    for k, (label, v) in enumerate(versions.items()):
        ax.bar(x + (k - (len(versions) - 1) / 2) * width, v.ratio[order], width,
               color=cp.METHOD_COLORS[k % len(cp.METHOD_COLORS)],
               label=f"{label} (mean {float(np.mean(v.ratio)):.3f})")
    ax.set_xlabel(f"sampled character (sorted by {names[1]} skating)")
    ax.set_ylabel(f"GMD foot-skating ratio ({metrics['skating']['metric_fps']:g} fps)")
    ax.set_title("foot skating per character: share of frames with a foot sliding in contact")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3, axis="y")
    fig.savefig(out / "skating.png", dpi=90)
    plt.close(fig)
    files.append("skating.png")
    # 4. Start delays.
    fig, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
    if delays.size:
        ax.hist(delays, bins=np.arange(0.0, max(delays.max(), 0.05) + 1.0 / fps, 1.0 / fps * 3),
                color="#756bb1")
    ax.set_xlabel("start delay (s): request to join")
    ax.set_ylabel("starts")
    d = metrics["start_delay_s"]
    ax.set_title(f"start delays: median {d['median']:.3f} s, p95 {d['p95']:.3f} s")
    ax.grid(alpha=0.3)
    fig.savefig(out / "delays.png", dpi=90)
    plt.close(fig)
    files.append("delays.png")
    if preview > 0:
        picks = representative(gain, min(preview, n_s))
        metrics["preview_characters"] = [int(sample_idx[j]) for j, _ in picks]
        t0 = time.perf_counter()
        write_gif(out / "preview.gif", clips, versions, sample_idx, picks, fps,
                  min(preview_seconds, seconds), progress)
        metrics["preview_s"] = time.perf_counter() - t0
        files.append("preview.gif")
    return files

