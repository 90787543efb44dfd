"""The report's plots: the mechanism on one character, then the feet, skating and delays.

The first three figures share a window of about four seconds around the moment
:func:`find_mechanism` picks: ``timeline.png`` (each slot's phases and the support they
combine to, naive crossfade above, crowdsync below), ``warp.png`` (the clock of the clip
that conflicts, both ways) and ``footprints.png`` (the feet on the floor from above).
Everything is drawn from the crowd's own frames of the sampled characters.
"""

from __future__ import annotations

import textwrap
import time

import numpy as np

from ..._engine.algebra import Phase
from .mechanism import SLOW, Mechanism, find_mechanism, representative
from .preview import write_gif

ROW_H = 0.8


def _runs(values: np.ndarray):
    """``(start, stop, value)`` of each run of equal values in ``int[F]``."""
    v = np.asarray(values)
    if v.size == 0:
        return []
    cut = np.flatnonzero(v[1:] != v[:-1]) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [v.size]])
    return [(int(a), int(b), int(v[a])) for a, b in zip(starts, stops)]


def _strip(ax, t, codes, y, colors, *, labels=True, hatch=None, edge="0.35"):
    """One row of boxes coloured by phase code (``-1``: nothing), ``t`` the frame starts."""
    from matplotlib.patches import Rectangle

    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    span = float(t[-1] - t[0]) + dt if t.size else 1.0
    for a, b, c in _runs(codes):
        if c < 0:
            continue
        err = c == int(Phase.ERR)
        ax.add_patch(Rectangle((t[a], y + 0.1), (b - a) * dt, ROW_H, facecolor=colors.get(c, "white"),
                               edgecolor="#67000d" if err else edge, lw=1.0 if err else 0.5))
        if labels and (b - a) * dt > 0.035 * span:
            ax.text(t[a] + (b - a) * dt / 2, y + 0.5, Phase(c).name, ha="center", va="center",
                    fontsize=7, color="white" if err else "k", fontweight="bold" if err else None)
    if hatch is not None:
        for a, b, on in _runs(np.asarray(hatch, np.int64)):
            if on:
                ax.add_patch(Rectangle((t[a], y + 0.1), (b - a) * dt, ROW_H, fill=False, hatch="//",
                                       edgecolor="0.2", lw=0))


def plot_mechanism(lib, sync, naive, i: int, window, requested, fps: float, title: str):
    """``timeline.png``: each slot's phases and their support, naive crossfade above, crowdsync below."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from ... import plot as cp

    k0, k1 = window
    t = np.arange(k0, k1) / fps
    clip = np.asarray(sync.clip_ids[i, k0:k1])
    w = np.asarray(sync.weights[i, k0:k1])
    used = [a for a in range(clip.shape[1]) if ((clip[:, a] >= 0) & (w[:, a] > 1e-3)).any()]
    rows = len(used) + 1
    fig, axes = plt.subplots(2, 1, figsize=(11, 1.8 + 0.95 * rows), sharex=True, constrained_layout=True)
    colors = cp.PHASE_COLORS
    req = np.asarray(requested[i])
    for ax, v, label in ((axes[0], naive, "naive crossfade: each clip at its own clock from its request"),
                         (axes[1], sync, "crowdsync: the same commands, synchronized")):
        on = (clip >= 0) & (w > 1e-3)
        for r, a in enumerate(used):
            y = rows - 1 - r
            codes = np.where(on[:, a], v.phases[i, k0:k1, a], -1)
            slow = (v.speed[i, k0:k1, a] < SLOW) & on[:, a]
            _strip(ax, t, codes, y, colors, hatch=slow)
            ax.plot(t, np.where(on[:, a], y + 0.1 + ROW_H * w[:, a], np.nan), color="k", lw=0.9)
            for a0, _, c in _runs(np.where(on[:, a], clip[:, a], -1)):
                if c >= 0:
                    ax.text(t[a0], y + 0.93, lib.names[c], fontsize=8, fontweight="bold", va="bottom")
        _strip(ax, t, np.asarray(v.support[i, k0:k1], np.int64), -0.0, colors)
        # A start: requested (dot), joined (arrow head); the naive clock starts at the dot.
        for kk, a in np.argwhere(req[k0:k1] >= 0):
            if a not in used:
                continue
            y = rows - 1 - used.index(int(a)) + 0.5
            tq, tj = req[k0 + kk, a] / fps, (k0 + kk) / fps
            ax.plot([tq], [y], "o", color="#3f007d", ms=4)
            if v is sync and tj - tq > 1e-6:
                ax.annotate("", xy=(tj, y), xytext=(tq, y),
                            arrowprops=dict(arrowstyle="->", color="#3f007d", lw=1.5))
        ax.set_ylim(-0.05, rows + 0.25)
        ax.set_yticks([rows - 1 - r + 0.5 for r in range(len(used))] + [0.5])
        ax.set_yticklabels([f"slot {a}" for a in used] + ["support"])
        ax.set_title(label, fontsize="medium", loc="left")
    axes[1].set_xlim(t[0], t[-1] + 1.0 / fps)
    axes[1].set_xlabel("time (s)")
    items = [Patch(facecolor=colors[int(p)], edgecolor="0.4", label=p.name)
             for p in (Phase.DS, Phase.RS, Phase.LS, Phase.FL)]
    items += [Patch(facecolor=colors[int(Phase.ERR)], edgecolor="#67000d", label="ERR: RS with LS"),
              Patch(facecolor="white", edgecolor="0.2", hatch="//", label=f"slowed (dτ/dt < {SLOW:g})"),
              Line2D([], [], color="k", lw=0.9, label="weight"),
              Line2D([], [], color="#3f007d", marker="o", ms=4, label="start requested → joined")]
    fig.legend(handles=items, loc="outside lower center", ncol=5, fontsize="small", frameon=False)
    fig.suptitle("\n".join(textwrap.wrap(title, 120)), fontsize="medium")
    return fig


def _unwrap(tau: np.ndarray, cycle: float) -> np.ndarray:
    tau = np.asarray(tau, np.float64)
    if not np.isfinite(cycle) or tau.size < 2:
        return tau
    d = np.diff(tau)
    d = d - np.round(d / cycle) * cycle
    return np.concatenate([[tau[0]], tau[0] + np.cumsum(d)])


def plot_clock(lib, sync, naive, i: int, window, slot: int, fps: float, cycles: np.ndarray, title: str):
    """``warp.png``: one slot's motion time against real time, both ways, and crowdsync's ``dτ/dt``."""
    import matplotlib.pyplot as plt

    k0, k1 = window
    t = np.arange(k0, k1) / fps
    clip = np.asarray(sync.clip_ids[i, k0:k1, slot])
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, constrained_layout=True)
    for a, b, c in _runs(clip):
        if c < 0:
            continue
        for v, label, style in ((naive, "naive crossfade (its own clock)", "--"),
                                (sync, "crowdsync (warped)", "-")):
            tau = _unwrap(v.motion_time[i, k0 + a:k0 + b, slot], cycles[c])
            tau = tau - lib.clips[c].tau0 if v is sync else tau
            a0.plot(t[a:b], tau, style, color="#de2d26" if v is naive else "#3182bd", lw=1.5,
                    label=f"{lib.names[c]}, {label}" if a == next(x for x, _, cc in _runs(clip) if cc == c) else None)
        a1.plot(t[a:b], sync.speed[i, k0 + a:k0 + b, slot], color="#3182bd", lw=1.5)
    a0.set_ylabel("clip time (s from the clip's start)")
    if a0.get_legend_handles_labels()[0]:
        a0.legend(fontsize="small", loc="upper left")
    a0.grid(alpha=0.3)
    a0.set_title(title, fontsize="medium")
    a1.axhline(1.0, color="0.5", lw=0.8, ls=":")
    a1.axhline(SLOW, color="0.5", lw=0.8, ls="--")
    a1.set_ylabel("crowdsync dτ/dt")
    a1.set_xlabel("time (s)")
    a1.set_title("speed of crowdsync's clip time (1: the clip's own pace; below 1 slowed, above hurried)",
                 fontsize="medium")
    a1.grid(alpha=0.3)
    return fig


RATE_RANGE = (0.67, 1.5)  # dτ/dt a viewer accepts as the clip's own motion


def rate_stats(sync, eps: float = 1e-6) -> dict:
    """dτ/dt of every weighted slot of the sampled characters' blended frames (more than one
    slot weighted): ``slot_frames``, ``in_range_share`` (within :data:`RATE_RANGE`), ``min``, ``max``."""
    w = np.asarray(sync.weights) > eps
    blended = (w.sum(axis=-1) >= 2)[..., None] & w
    r = np.asarray(sync.speed, np.float64)[blended]
    lo, hi = RATE_RANGE
    if not r.size:
        return dict(slot_frames=0, in_range_share=None, min=None, max=None, range=list(RATE_RANGE))
    return dict(slot_frames=int(r.size), in_range_share=float(np.mean((r >= lo) & (r <= hi))),
                min=float(r.min()), max=float(r.max()), range=list(RATE_RANGE))


def _slowest(sync, m: Mechanism, fps: float) -> int:
    """The conflicting slot crowdsync slowed most near the moment (else the right foot's)."""
    slots = [x[0] for x in (m.right, m.left) if x is not None] or [0]
    k0, k1 = max(0, m.frame - int(fps)), m.frame + int(fps) + 1
    dev = [float(np.min(sync.speed[m.index, k0:k1, a], initial=1.0)) for a in slots]
    return slots[int(np.argmin(dev))]


def describe(m: Mechanism, lib, clip_ids, who: int, fps: float) -> str:
    """One line that says what the mechanism figures show."""
    t = m.frame / fps
    if not m.conflict:
        if m.delay is None:
            return f"character {who}: no naive conflict and no delayed start in this sample"
        a, q, j = m.delay
        return (f"character {who}: no naive conflict in this sample; crowdsync delays the start of "
                f"{lib.names[int(clip_ids[j, a])]} (slot {a}) by {(j - q) / fps:.2f} s at {q / fps:.2f} s")
    if m.right is None or m.left is None:
        line = f"character {who}, {t:.2f} s: the naive crossfade's clips combine to ERR"
    else:
        (ra, rc), (la, lc) = m.right, m.left
        line = (f"character {who}, {t:.2f} s: the naive crossfade plants the right foot of "
                f"{lib.names[rc]} (slot {ra}) and the left of {lib.names[lc]} (slot {la}) at once")
    if m.delay is not None:
        a, q, j = m.delay
        line += f"; crowdsync delays slot {a}'s start by {(j - q) / fps:.2f} s to a step where the feet agree"
    if m.slowed_frames:
        line += f"; crowdsync slows one of them for {m.slowed_frames} frames (hatched) so their steps agree"
    if m.delay is None and not m.slowed_frames:
        line += "; crowdsync, given the same commands, starts the clip on the element matching the feet"
    return line


def write_report(out, clips, metrics, sample_idx, versions, requested, delays, fps, seconds, preview,
                 preview_seconds, progress) -> list[str]:
    """Writes the PNG plots and ``preview.gif``; records what they show in ``metrics``.

    Args:
      versions: ``{label: Version}``, synchronized first, naive crossfade second.
      requested: ``int[S, F, A]`` request frame of each start at its join frame (-1 elsewhere).
      delays: ``float[D]`` every start delay of the crowd, seconds.
    """
    import matplotlib.pyplot as plt

    from ... import plot as cp
    from .posing import cycle_lengths

    files = []
    lib = clips.library
    names = list(versions)
    sync, naive = versions[names[0]], versions[names[1]]
    n_s = len(sample_idx)
    conflict = naive.support == int(Phase.ERR)
    datum = "y = 0" if clips.floor is not None else "each character's lowest foot"

    def save(fig, name):
        fig.savefig(out / name, dpi=80)
        plt.close(fig)
        files.append(name)

    # 1. The mechanism: a naive RS + LS conflict and what crowdsync does instead.
    m = find_mechanism(conflict, requested, sync.speed, sync.weights, naive.phases, sync.clip_ids, fps)
    k0, k1 = m.window
    i, who = m.index, int(sample_idx[m.index])
    line = describe(m, lib, sync.clip_ids[i], who, fps)
    metrics["timeline"] = {
        "character": who, "moment_s": m.frame / fps, "window_s": [k0 / fps, k1 / fps],
        "naive_conflict": m.conflict, "naive_conflict_frames": m.conflict_frames,
        "naive_conflict_frames_character": int(conflict[i].sum()),
        "synchronized_conflict_frames": int((sync.support[i] == int(Phase.ERR)).sum()),
        "delayed_start_s": None if m.delay is None else (m.delay[2] - m.delay[1]) / fps,
        "slowed_frames": m.slowed_frames,
        "sampled_characters_with_naive_conflict": m.characters_with_conflict,
        "sampled_characters": n_s, "shows": line,
    }
    save(plot_mechanism(lib, sync, naive, i, m.window, requested, fps, line), "timeline.png")
    slot = m.delay[0] if m.delay is not None else _slowest(sync, m, fps)
    on = np.asarray(sync.weights[i, k0:k1, slot]) > 1e-6
    shown = np.asarray(sync.speed[i, k0:k1, slot], np.float64)[on]
    metrics["timeline"].update(
        warp_slot=int(slot),
        warp_clips=sorted({lib.names[int(c)] for c in np.asarray(sync.clip_ids[i, k0:k1, slot])[on] if c >= 0}),
        warp_rate_min=float(shown.min()) if shown.size else None,
        warp_rate_max=float(shown.max()) if shown.size else None)
    metrics["rates"] = rate_stats(sync)
    save(plot_clock(lib, sync, naive, i, m.window, slot, fps, cycle_lengths(clips.rig),
                    f"character {who}, slot {slot}: clip time, {k0 / fps:.1f}-{k1 / fps:.1f} s"), "warp.png")
    save(cp.plot_footprints({label: v.positions[i] for label, v in versions.items()}, fps, clips.feet,
                            floor=clips.floor, frames=(k0, k1),
                            title=f"character {who}, {k0 / fps:.1f}-{k1 / fps:.1f} s: feet on the floor "
                                  f"from above (contact and skating measured above {datum})"),
         "footprints.png")

    # 2. A representative character's feet: the median of the sample for the skating gain
    # of the constrained pair (naive + contact lock minus synchronized + support lock).
    a, b = (names[2], names[3]) if len(names) >= 4 else (names[0], names[1])
    gain = versions[b].ratio - versions[a].ratio
    (j, _), = representative(gain, 1)
    rule = f"the median of the {n_s} sampled characters for {b} minus {a} skating ratio (not a best case)"
    fig = cp.plot_feet({label: v.positions[j] for label, v in versions.items()}, fps=fps,
                       feet=clips.feet, floor=clips.floor)
    fig.suptitle(f"character {int(sample_idx[j])}: {rule}; heights above {datum}", fontsize="medium")
    save(fig, "feet.png")
    metrics["feet_character"] = int(sample_idx[j])
    metrics["feet_character_rule"] = rule
    # 3. Skating ratio of every sampled character, every version.
    fig, ax = plt.subplots(figsize=(8, 3.6), constrained_layout=True)
    order = np.argsort(naive.ratio, kind="stable")
    x = np.arange(len(order))
    width = 0.8 / len(versions)
    for k, (label, v) in enumerate(versions.items()):
        ax.bar(x + (k - (len(versions) - 1) / 2) * width, v.ratio[order], width,
               color=cp.METHOD_COLORS[k % len(cp.METHOD_COLORS)],
               label=f"{label} (mean {float(np.mean(v.ratio)):.3f})")
    ax.set_xlabel(f"sampled character (sorted by {names[1]} skating)")
    ax.set_ylabel(f"GMD ratio, above {'y = 0' if clips.floor is not None else 'lowest foot'}")
    ax.set_title("foot skating per character: share of frames with a foot sliding in contact")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3, axis="y")
    save(fig, "skating.png")
    # 4. Start delays.
    fig, ax = plt.subplots(figsize=(7, 3.2), constrained_layout=True)
    if delays.size:
        ax.hist(delays, bins=np.arange(0.0, max(delays.max(), 0.05) + 1.0 / fps, 1.0 / fps * 3),
                color="#756bb1")
    ax.set_xlabel("start delay (s): request to join")
    ax.set_ylabel("starts")
    d = metrics["start_delay_s"]
    ax.set_title(f"start delays of the whole crowd: median {d['median']:.3f} s, p95 {d['p95']:.3f} s")
    ax.grid(alpha=0.3)
    save(fig, "delays.png")
    if preview > 0:
        others = [p for p in representative(gain, min(preview, n_s)) if p[0] != i]
        picks = ([(i, None)] + others)[:preview]
        metrics["preview_characters"] = [int(sample_idx[p]) for p, _ in picks]
        t0 = time.perf_counter()
        span = min(preview_seconds, seconds)
        g0 = max(0, min(int(round(m.frame - span * fps / 2)), int(round((seconds - span) * fps))))
        write_gif(out / "preview.gif", clips, versions, sample_idx, picks, fps, (g0, g0 + int(round(span * fps))),
                  progress)
        metrics["preview_s"] = time.perf_counter() - t0
        metrics["preview_window_s"] = [g0 / fps, g0 / fps + span]
        files.append("preview.gif")
    return files
