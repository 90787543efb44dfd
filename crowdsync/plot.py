"""Plots of synchronized timelines, warps, feet and budgets (matplotlib).

Every function takes an optional ``ax`` (a matplotlib ``Axes``; a new figure is made when
it is ``None``) and returns the ``Figure`` it drew on, so plots can be composed into one
figure or saved on their own::

    import crowdsync as cs
    import crowdsync.plot as csplot

    tl = cs.synchronize(lib, schedule, duration=4.0)
    csplot.plot_timeline(tl).savefig("timeline.png")

* :func:`plot_timeline`: one character's support-phase timeline, each action and their
  combination (the paper's Figure 9).
* :func:`plot_warp`: the time warp of the actions of one slot, knots and smoothed curve
  (the paper's Figure 10).
* :func:`plot_feet`: foot heights and horizontal foot speeds of several versions of one
  character (synchronized, naive crossfade, ...; the paper's Figure 12).
* :func:`plot_footprints`: the feet traced on the floor from above, one panel per version,
  side by side: a planted foot is a dot, a sliding one a streak.
* :func:`plot_budget`: milliseconds per frame against the number of characters, with the
  60 fps budget line.

Phase colours are those of :func:`crowdsync.motion.plot_phases` (``DS`` blue, ``RS`` orange,
``LS`` green, ``FL`` lilac); ``ERR`` (a right-foot support blended with a left-foot one:
never planned by crowdsync, what a naive crossfade shows) is red. Functions that compare
versions of a character take them as a mapping ``{label: data}``, in drawing order, so a
comparison can hold any number of methods.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from ._engine.algebra import Phase
from .motion import PHASE_COLORS as _CONTACT_COLORS
from .pose import (
    GMD_HEIGHT,
    GMD_RATE,
    GMD_SPEED,
    GMD_WINDOW,
    foot_indices,
    skating_ratio,
    sliding_speed,
    window_mean,
)

PHASE_COLORS = {**{int(k): v for k, v in _CONTACT_COLORS.items()}, int(Phase.ERR): "#de2d26"}
"""Fill colour of each phase code."""

BUDGET_MS = 1000.0 / 60.0
"""The frame budget at 60 fps, in milliseconds."""

METHOD_COLORS = ("#3182bd", "#de2d26", "#31a354", "#756bb1", "#e6550d", "#636363")
"""Colour of each compared version, in order (synchronized first)."""

__all__ = ["plot_timeline", "plot_warp", "plot_feet", "plot_footprints", "plot_budget",
           "PHASE_COLORS", "METHOD_COLORS", "BUDGET_MS"]


def _axes(ax, figsize):
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, constrained_layout=True)
        return fig, ax
    return ax.figure, ax


def _check_timeline(timeline):
    from ._engine.timeline import Timeline

    if not isinstance(timeline, Timeline):
        raise TypeError(f"timeline: expected a crowdsync.Timeline, got {type(timeline).__name__}")


def _step_ends(tl) -> np.ndarray:
    """Real end time of every step (the next one's start; the timeline's end for the last)."""
    start = np.asarray(tl.step_start, np.float64)
    end = np.empty_like(start)
    end[:-1] = start[1:]
    if start.size:
        last = float(tl.frame_time[-1]) if len(tl.frame_time) else float(start[-1])
        end[-1] = max(last, start[-1])
    return end


def _phase_legend(ax, extra=()):
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=PHASE_COLORS[int(p)], edgecolor="0.4", label=p.name)
               for p in (Phase.DS, Phase.RS, Phase.LS, Phase.FL)]
    items = handles + list(extra)
    ax.legend(handles=items, loc="upper center", bbox_to_anchor=(0.5, -0.14),
              ncol=min(len(items), 6), fontsize="small", frameon=False)


def plot_timeline(timeline, ax=None, *, title: str | None = None,
                  compare: Mapping[str, np.ndarray] | None = None):
    """One character's support-phase timeline (the paper's Figure 9).

    One row per slot that plays something, top to bottom, then a row with the combined
    support, then one row per entry of ``compare`` (another way of playing the same
    clips, e.g. a naive crossfade: the phases its weighted clips combine to, frame by
    frame, ``ERR`` in red). Each step is a box coloured by the phase its action shows; a held element
    (its last synchronized element enlarged, rule 2) is hatched ``//``, a released one
    (rule 3, counted as ``DS``) hatched ``xx`` with a red edge. The black line in each row
    is the action's blend weight (0 at the bottom of the row, 1 at the top). A start that
    waited is drawn as an arrow from its request to its join; a dropped start as a red
    cross at its request time.

    Args:
      timeline: a :class:`crowdsync.Timeline` (from :func:`crowdsync.synchronize`).
      ax: the ``Axes`` to draw on (default: a new figure's).
      title: the axes title (default: a summary of the timeline).
      compare: optional ``{label: int[F]}``: per frame of the timeline, the support phase
        code another method shows (:data:`PHASE_COLORS`).

    Returns:
      The matplotlib ``Figure``.

    Raises:
      ValueError: a ``compare`` entry whose length is not the timeline's frame count.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    from ._engine.timeline import Start

    _check_timeline(timeline)
    tl = timeline
    compare = dict(compare or {})
    nf = len(tl.frame_time)
    for label, sup in compare.items():
        if np.shape(sup) != (nf,):
            raise ValueError(f"compare[{label!r}]: expected shape ({nf},), got {np.shape(sup)}")
    extra_rows = len(compare)
    fig, ax = _axes(ax, (11, 1.0 + 0.75 * (tl.slots + 1 + extra_rows)))
    names = tl.clip_names
    start = np.asarray(tl.step_start, np.float64)
    end = _step_ends(tl)
    clip = np.asarray(tl.step_clip)
    used = [a for a in range(tl.slots) if (clip[:, a] >= 0).any()]
    base = extra_rows                                         # compare rows at the bottom
    rows = {a: base + len(used) - i for i, a in enumerate(used)}   # slot -> row base
    t_end = float(tl.frame_time[-1]) if len(tl.frame_time) else (float(end[-1]) if end.size else 1.0)
    for a in used:
        y = rows[a]
        prev = -1
        for s in range(tl.num_steps):
            c = int(clip[s, a])
            if c < 0:
                prev = -1
                continue
            ph = int(tl.step_phase[s, a])
            held = bool(tl.step_held[s, a])
            rel = bool(tl.step_released[s, a])
            x0 = start[s] + (float(tl.step_join_offset[s, a]) if tl.step_fresh[s, a] else 0.0)
            w = max(end[s] - x0, 0.0)
            ax.add_patch(Rectangle((x0, y + 0.1), w, 0.8, facecolor=PHASE_COLORS.get(ph, "white"),
                                   edgecolor="#de2d26" if rel else "0.35", lw=1.2 if rel else 0.6,
                                   hatch="xx" if rel else ("//" if held else None)))
            if w > 0.06 * (t_end / 10.0):
                ax.text(x0 + w / 2, y + 0.5, Phase(ph).name, ha="center", va="center", fontsize=7)
            if c != prev or tl.step_fresh[s, a]:
                ax.text(x0, y + 0.93, names[c] if 0 <= c < len(names) else str(c), ha="left",
                        va="bottom", fontsize=8, fontweight="bold")
            prev = c
        wt = np.asarray(tl.weight[:, a], np.float64)
        on = np.asarray(tl.clip[:, a]) >= 0
        ax.plot(tl.frame_time, np.where(on, y + 0.1 + 0.8 * wt, np.nan), color="k", lw=1.0)
    for s in range(tl.num_steps):
        sup = int(tl.step_support[s])
        ax.add_patch(Rectangle((start[s], base + 0.1), max(end[s] - start[s], 0.0), 0.8,
                               facecolor=PHASE_COLORS.get(sup, "white"), edgecolor="0.35", lw=0.6))
        if end[s] - start[s] > 0.06 * (t_end / 10.0):
            ax.text((start[s] + end[s]) / 2, base + 0.5, Phase(sup).name, ha="center",
                    va="center", fontsize=7)
    ft = np.asarray(tl.frame_time, np.float64)
    conflict = False
    for r, (label, sup) in enumerate(compare.items()):
        y = extra_rows - 1 - r
        sup = np.asarray(sup)
        for i, j, ph in _runs(sup.astype(np.int64)):
            x0 = ft[i] - 1.0 / tl.fps
            x1 = ft[j - 1]
            err = ph == int(Phase.ERR)
            conflict |= err
            ax.add_patch(Rectangle((x0, y + 0.1), x1 - x0, 0.8, facecolor=PHASE_COLORS.get(ph, "white"),
                                   edgecolor="0.35" if not err else "#67000d", lw=0.6 if not err else 1.0))
            if x1 - x0 > 0.06 * (t_end / 10.0):
                ax.text((x0 + x1) / 2, y + 0.5, Phase(ph).name, ha="center", va="center", fontsize=7,
                        color="white" if err else "k", fontweight="bold" if err else None)
    delayed = dropped = False
    for r in tl.commands:
        c = r.command
        if not isinstance(c, Start) or c.slot not in rows:
            if isinstance(c, Start) and r.dropped:
                ax.plot([c.t], [len(used) + 0.5], "x", color="#de2d26", ms=8, mew=2)
                dropped = True
            continue
        y = rows[c.slot] + 0.5
        if r.dropped:
            ax.plot([c.t], [y], "x", color="#de2d26", ms=8, mew=2)
            dropped = True
        elif r.delay is not None and r.delay > 1e-6:
            ax.annotate("", xy=(r.join_time, y), xytext=(c.t, y),
                        arrowprops=dict(arrowstyle="->", color="#3f007d", lw=1.5))
            ax.plot([c.t], [y], "o", color="#3f007d", ms=4)
            delayed = True
    ax.set_xlim(0.0, t_end)
    ax.set_ylim(0.0, base + len(used) + 1.15)
    ax.set_yticks([rows[a] + 0.5 for a in used] + [base + 0.5]
                  + [extra_rows - 1 - r + 0.5 for r in range(extra_rows)])
    ax.set_yticklabels([f"slot {a}: {_slot_clips(tl, a)}" for a in used] + ["support (crowdsync)"]
                       + [f"support ({label})" for label in compare])
    ax.set_xlabel("time (s)")
    if title is None:
        title = (f"support-phase timeline: {tl.num_steps} steps, window {tl.window}, "
                 f"{int(np.asarray(tl.step_held).sum())} held elements")
    ax.set_title(title)
    extra = [Patch(facecolor="white", edgecolor="0.35", hatch="//", label="held"),
             Line2D([], [], color="k", lw=1.0, label="weight")]
    if np.asarray(tl.step_released).any():
        extra.append(Patch(facecolor="white", edgecolor="#de2d26", hatch="xx", label="released"))
    if delayed:
        extra.append(Line2D([], [], color="#3f007d", marker="o", ms=4, label="delayed start"))
    if dropped:
        extra.append(Line2D([], [], color="#de2d26", marker="x", ls="", ms=7, label="dropped start"))
    if conflict:
        extra.insert(0, Patch(facecolor=PHASE_COLORS[int(Phase.ERR)], edgecolor="#67000d",
                              label="ERR: right and left foot planted at once"))
    _phase_legend(ax, extra)
    return fig


def _slot_clips(tl, a: int) -> str:
    """The clip names a slot plays, in order of first use."""
    seen = []
    for c in np.asarray(tl.step_clip[:, a]):
        name = tl.clip_names[c] if 0 <= c < len(tl.clip_names) else None
        if name is not None and name not in seen:
            seen.append(name)
    return ", ".join(seen[:3]) + (", ..." if len(seen) > 3 else "")


def _runs(ids: np.ndarray):
    """``(start, stop, value)`` of the runs of equal non-negative values in ``ids``."""
    out = []
    i, n = 0, ids.size
    while i < n:
        if ids[i] < 0:
            i += 1
            continue
        j = i
        while j + 1 < n and ids[j + 1] == ids[i]:
            j += 1
        out.append((i, j + 1, int(ids[i])))
        i = j + 1
    return out


def _unwrap(tau: np.ndarray, cycle: float | None) -> np.ndarray:
    """Undoes the modulo-cycle wrap of a cyclic clip's motion time (the warp is monotone)."""
    tau = np.asarray(tau, np.float64)
    if tau.size < 2:
        return tau.copy()
    d = np.diff(tau)
    add = np.zeros_like(d)
    wrap = np.flatnonzero(d < -1e-6)
    if cycle is not None and cycle > 0:
        add[wrap] = cycle
    else:
        # The increment across the wrap, estimated from the frames on both sides of it.
        for i in wrap:
            side = [d[j] for j in (i - 1, i + 1) if 0 <= j < d.size and d[j] >= 0]
            add[i] = -d[i] + (float(np.mean(side)) if side else 0.0)
    return tau + np.concatenate([[0.0], np.cumsum(add)])


def plot_warp(timeline, slot: int, ax=None, *, library=None, title: str | None = None):
    """The time warp of each action played in ``slot`` (the paper's Figure 10).

    For each action (a run of frames of one clip in the slot), its knots ``(T_k, τ_k)``
    (step boundaries, and the action's motion time there) as dots, the piecewise-linear
    warp through them (dashed) and the smoothed warp the frames actually played (solid),
    with the action's own clock (slope 1 from its first knot, dotted) for comparison.
    A cyclic clip's motion time, which the timeline keeps modulo the cycle, is unwrapped.
    Times are real times; with a rate other than 1 the warp is in character time, scaled.
    With a pair of axes, the second shows the warp's speed ``dτ/dt`` (1: the clip's own
    pace; below 1 it is slowed or held, above 1 hurried), where a bend is easy to see.

    Args:
      timeline: a :class:`crowdsync.Timeline`.
      slot: the slot, in ``[0, timeline.slots)``.
      ax: the ``Axes`` to draw on (default: a new figure's), or a pair ``(warp, speed)``.
      library: the :class:`crowdsync.ClipLibrary` the timeline was made with (optional:
        gives exact cycle lengths for unwrapping; otherwise estimated from the wraps).
      title: the axes title.

    Returns:
      The matplotlib ``Figure``.

    Raises:
      ValueError: a slot outside ``[0, timeline.slots)``.
    """
    _check_timeline(timeline)
    tl = timeline
    if isinstance(slot, bool) or not isinstance(slot, (int, np.integer)) or not 0 <= int(slot) < tl.slots:
        raise ValueError(f"slot: {slot!r} must be an integer in [0, {tl.slots})")
    slot = int(slot)
    ax_speed = None
    if isinstance(ax, (list, tuple, np.ndarray)):
        ax, ax_speed = ax
        fig = ax.figure
    else:
        fig, ax = _axes(ax, (8, 4.5))
    t = np.asarray(tl.frame_time, np.float64)
    clip_f = np.asarray(tl.clip[:, slot])
    step_t = np.asarray(tl.step_start, np.float64) + np.asarray(tl.step_join_offset[:, slot], np.float64)
    step_c = np.asarray(tl.step_clip[:, slot])
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    drawn = 0
    for k, (i, j, c) in enumerate(_runs(clip_f)):
        cycle = None
        if library is not None and 0 <= c < len(library):
            cl = library.clips[c]
            cycle = float(cl.total) if cl.cyclic else None
        tau = _unwrap(np.asarray(tl.motion_time[i:j, slot], np.float64), cycle)
        col = colors[k % len(colors)]
        name = tl.clip_names[c] if 0 <= c < len(tl.clip_names) else str(c)
        label = f"{name} (from {t[i] - 1.0 / tl.fps:.2f} s)"
        ax.plot(t[i:j], tau, color=col, lw=2.0, label=label)
        if ax_speed is not None and j - i >= 2:
            ax_speed.plot(t[i + 1:j], np.diff(tau) * tl.fps, color=col, lw=1.5, label=label)
        t0, t1 = t[i] - 1.0 / tl.fps, t[j - 1]
        # (float32 times: a knot at a frame time may land a few ulps either side of it)
        ks = np.flatnonzero((step_c == c) & (step_t >= t0 - 1e-5) & (step_t <= t1 + 1e-5))
        if ks.size:
            kt = step_t[ks]
            kv = np.asarray(tl.step_knot[ks, slot], np.float64)
            # Put each knot on the unwrapped curve's branch (knots are kept modulo the cycle too).
            ref = np.interp(kt, t[i:j], tau)
            per = cycle
            if per is None:
                wraps = np.diff(tau) - np.diff(np.asarray(tl.motion_time[i:j, slot], np.float64))
                per = float(wraps[wraps > 1e-6][0]) if (wraps > 1e-6).any() else None
            if per:
                kv = kv + np.round((ref - kv) / per) * per
            ax.plot(kt, kv, "o", color=col, ms=5, mec="k", mew=0.6)
            ax.plot(kt, kv, "--", color=col, lw=0.9, alpha=0.8)
            ax.plot([kt[0], t1], [kv[0], kv[0] + (t1 - kt[0])], ":", color=col, lw=1.0)
        drawn += 1
    if drawn == 0:
        ax.text(0.5, 0.5, f"nothing played in slot {slot}", transform=ax.transAxes, ha="center")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("motion time (s)")
    ax.set_title(title or f"time warp of slot {slot}", fontsize="medium")
    if drawn:
        from matplotlib.lines import Line2D

        styles = [Line2D([], [], color="0.3", marker="o", ls="", ms=5, mec="k", mew=0.6,
                         label="knots (step boundaries)"),
                  Line2D([], [], color="0.3", ls="--", lw=0.9, label="linear warp"),
                  Line2D([], [], color="0.3", ls="-", lw=2.0, label="smoothed warp (played)"),
                  Line2D([], [], color="0.3", ls=":", lw=1.0, label="own clock (slope 1)")]
        clips_legend = ax.legend(fontsize="small", loc="upper left", title="clip",
                                 title_fontsize="small")
        ax.add_artist(clips_legend)
        ax.legend(handles=styles, fontsize="small", loc="lower right")
    ax.grid(alpha=0.3)
    if ax_speed is not None:
        ax_speed.axhline(1.0, color="0.4", ls=":", lw=1.0, label="own pace (1)")
        ax_speed.set_xlabel("time (s)")
        ax_speed.set_ylabel("dτ/dt (motion s per s)")
        ax_speed.set_title("speed of the warp: below 1 slowed or held, above 1 hurried",
                           fontsize="medium")
        ax_speed.grid(alpha=0.3)
        ax_speed.legend(fontsize="small", loc="upper right")
    return fig


def _methods(positions, positions_naive, labels) -> dict:
    """``{label: float64[F, J, 3]}`` from a mapping, or from the two-version call."""
    if isinstance(positions, Mapping):
        if positions_naive is not None:
            raise ValueError("positions_naive: give either a mapping of versions or two arrays")
        methods = dict(positions)
    else:
        if positions_naive is None:
            raise ValueError("positions_naive: missing (or pass a mapping {label: positions})")
        if len(labels) != 2:
            raise ValueError(f"labels: expected two names, got {labels!r}")
        methods = {labels[0]: positions, labels[1]: positions_naive}
        fields = ("positions_sync", "positions_naive")
    if not methods:
        raise ValueError("positions: no version to plot")
    out = {}
    for k, (name, p) in enumerate(methods.items()):
        p = np.asarray(p, np.float64)
        if p.ndim != 3 or p.shape[-1] != 3:
            field = fields[k] if not isinstance(positions, Mapping) else f"positions[{name!r}]"
            raise ValueError(f"{field}: expected shape [F, J, 3], got {p.shape}")
        out[str(name)] = p
    return out


def _check_fps(fps):
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: {fps!r} must be a finite number > 0")


def _foot_tracks(p, fps, idx, up_axis, floor):
    """Heights above the datum, horizontal positions and speeds of the feet's contact joints."""
    datum = float(p[:, idx, up_axis].min()) if floor is None else float(floor)
    horiz = [a for a in range(3) if a != up_axis]
    h = p[:, idx, up_axis] - datum
    xy = p[:, idx][..., horiz]
    v = np.zeros_like(h)
    if p.shape[0] >= 2:
        d = np.linalg.norm(np.diff(xy, axis=0), axis=-1) * float(fps)
        v[1:] = d
        v[0] = d[0]
    return datum, h, xy, v


def _metrics_tag(p, fps, idx, up_axis, datum):
    sr = skating_ratio(p, fps, idx, up_axis=up_axis, floor=datum).ratio
    sl = sliding_speed(p, fps, idx, up_axis=up_axis, floor=datum).speed
    sl_txt = f"{float(sl):.1f} cm/s" if np.isfinite(sl) else "no contact"
    return f"skating {float(sr):.3f}, sliding {sl_txt}"


def _datum_name(floor, up_axis: int) -> str:
    """The height datum as a label says it: ``y = 0`` (or its axis), else the lowest foot."""
    if floor is None:
        return "each version's lowest foot"
    return f"{'xyz'[up_axis]} = {float(floor):g}"


FOOT_COLORS = ("tab:blue", "tab:orange")
"""Colour of the left and the right foot in :func:`plot_feet` and :func:`plot_footprints`."""


def plot_feet(positions_sync, positions_naive=None, fps=None, feet=None, ax=None, *,
              floor=0.0, up_axis: int = 1, labels: Sequence[str] = ("synchronized", "naive crossfade")):
    """Foot heights and horizontal foot speeds of versions of a character (the paper's Figure 12).

    Top panel: the height of each foot's contact joint (the toe, else the ankle) above
    ``floor``, with the 5 cm contact height of the skating metrics. Bottom panel: the
    horizontal speed of each foot on the frames where it is in contact (below 5 cm), the
    speed a planted foot should not have, with the 0.5 m/s sliding speed of the metric.
    Left foot blue, right foot orange; one line style per version (solid, dashed,
    dotted, dash-dot). The legend gives the GMD skating ratio and the mean sliding speed
    (:func:`crowdsync.pose.skating_ratio`, :func:`crowdsync.pose.sliding_speed`) of each version.

    Args:
      positions_sync: ``float[F, J, 3]`` world joint positions (metres) with
        synchronization, or a mapping ``{label: float[F, J, 3]}`` of any number of
        versions (then ``positions_naive`` is None and ``labels`` unused).
      positions_naive: ``float[F', J, 3]`` the same character without it.
      fps: their frame rate.
      feet: a :class:`crowdsync.motion.FootJoints` or two joint indices (left, right).
      ax: ``None`` (a new figure with both panels), a pair of ``Axes`` (heights, speeds)
        or one ``Axes`` (the speed panel only).
      floor: the height datum in metres (``None``: the lowest foot height of each version).
      up_axis: the vertical axis.
      labels: names of the two versions.

    Returns:
      The matplotlib ``Figure``.
    """
    import matplotlib.pyplot as plt

    methods = _methods(positions_sync, positions_naive, labels)
    _check_fps(fps)
    if feet is None:
        raise ValueError("feet: missing (a crowdsync.motion.FootJoints or two joint indices)")
    idx = foot_indices(feet, min(p.shape[1] for p in methods.values()))
    if ax is None:
        fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
        ax_h, ax_v = axes
    elif isinstance(ax, (list, tuple, np.ndarray)):
        ax_h, ax_v = ax
        fig = ax_v.figure
    else:
        ax_h, ax_v = None, ax
        fig = ax.figure
    side = ["left", "right"] + [f"foot {i}" for i in range(2, idx.size)]
    styles = ("-", "--", ":", "-.")
    colors = FOOT_COLORS + ("tab:green", "tab:red")
    for m, (lab, p) in enumerate(methods.items()):
        ls = styles[m % len(styles)]
        datum, h, _, v = _foot_tracks(p, fps, idx, up_axis, floor)
        t = np.arange(p.shape[0]) / float(fps)
        contact = h < GMD_HEIGHT
        tag = f"{lab}: {_metrics_tag(p, fps, idx, up_axis, datum)}"
        for k in range(idx.size):
            col = colors[k % len(colors)]
            if ax_h is not None:
                ax_h.plot(t, h[:, k], ls, color=col, lw=1.2,
                          label=f"{side[k]} foot, {lab}" if k < 2 else None)
            ax_v.plot(t, np.where(contact[:, k], v[:, k], np.nan), ls, color=col, lw=1.2,
                      label=tag if k == 0 else None)
    if ax_h is not None:
        ax_h.axhline(GMD_HEIGHT, color="0.5", lw=0.8, ls=":")
        ax_h.set_ylabel(f"foot height above {_datum_name(floor, up_axis)} (m)")
        ax_h.legend(fontsize="small", ncol=2, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax_h.set_title("foot heights (left blue, right orange); below the dotted 5 cm line a "
                       "foot is in contact", fontsize="medium")
        ax_h.grid(alpha=0.3)
    ax_v.set_ylabel("horizontal speed in contact (m/s)")
    ax_v.set_xlabel("time (s)")
    ax_v.axhline(GMD_SPEED, color="0.5", lw=0.8, ls=":")
    ax_v.set_title(f"speed of the feet in contact (above the dotted {GMD_SPEED:g} m/s: sliding)",
                   fontsize="medium")
    ax_v.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax_v.grid(alpha=0.3)
    return fig


def plot_footprints(positions: Mapping[str, np.ndarray], fps: float, feet, axes=None, *,
                    floor=0.0, up_axis: int = 1, frames=None, title: str | None = None):
    """The feet traced on the floor from above, one panel per version, on the same path.

    Each foot's contact joint (the toe, else the ankle) is traced on the floor plane
    (left foot blue, right foot orange, a thin line for its whole path). Frames where it
    is in contact (below 5 cm) are dots: a planted foot leaves a single dot per step, a
    foot that slides leaves a streak, and contact frames that the GMD metric would call
    sliding (faster than 0.5 m/s, and on average over its 0.25 s window) are ringed in red. The floor is drawn in path
    coordinates, the same for every version: along the main direction of travel
    (horizontal, metres from the first frame) and across it (vertical, magnified), one
    panel per version stacked so that steps line up; each panel's title gives its
    skating ratio and mean sliding speed over the frames shown.

    Args:
      positions: ``{label: float[F, J, 3]}`` world joint positions in metres, in drawing
        order (e.g. synchronized, naive crossfade, ...).
      fps: their frame rate.
      feet: a :class:`crowdsync.motion.FootJoints` or two joint indices (left, right).
      axes: a sequence of one ``Axes`` per version (default: a new figure).
      floor: the height datum in metres (``None``: the lowest foot height of each version).
      up_axis: the vertical axis.
      frames: optional ``slice`` (or ``(start, stop)``) of frames to draw.
      title: the figure's title.

    Returns:
      The matplotlib ``Figure``.

    Raises:
      ValueError: an empty mapping, bad shapes, a bad ``fps``.
    """
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    methods = _methods(positions, None, ())
    _check_fps(fps)
    idx = foot_indices(feet, min(p.shape[1] for p in methods.values()))[:2]
    if isinstance(frames, tuple):
        frames = slice(*frames)
    if frames is not None:
        methods = {k: p[frames] for k, p in methods.items()}
    if axes is None:
        fig, axes = plt.subplots(len(methods), 1, figsize=(10, 1.2 + 2.2 * len(methods)),
                                 squeeze=False, sharex=True, sharey=True, constrained_layout=True)
        axes = list(axes[:, 0])
    else:
        axes = list(axes)
        if len(axes) != len(methods):
            raise ValueError(f"axes: expected {len(methods)} Axes (one per version), got {len(axes)}")
        fig = axes[0].figure
    # Path coordinates from the first version's feet: origin at their first frame, the
    # first axis along the main direction of travel.
    first = next(iter(methods.values()))
    _, _, xy0, _ = _foot_tracks(first, fps, idx, up_axis, floor)
    pts = xy0.reshape(-1, 2)
    origin = xy0[0].mean(axis=0) if xy0.shape[0] else np.zeros(2)
    if pts.shape[0] >= 2 and np.ptp(pts, axis=0).max() > 1e-6:
        _, _, vt = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
        along = vt[0]
        if xy0.shape[0] >= 2 and np.dot(xy0[-1].mean(axis=0) - xy0[0].mean(axis=0), along) < 0:
            along = -along
    else:
        along = np.array([1.0, 0.0])
    across = np.array([-along[1], along[0]])
    for ax, (lab, p) in zip(axes, methods.items()):
        datum, h, xy, v = _foot_tracks(p, fps, idx, up_axis, floor)
        rel = xy - origin
        u, w = rel @ along, rel @ across
        contact = h < GMD_HEIGHT
        # Sliding as the GMD metric counts it: fast now and on average over its window.
        mean = window_mean(v, max(1, int(round(GMD_WINDOW * float(fps) / GMD_RATE))))
        for k in range(idx.size):
            col = FOOT_COLORS[k % 2]
            ax.plot(u[:, k], w[:, k], "-", color=col, lw=0.6, alpha=0.5)
            c = contact[:, k]
            ax.plot(u[c, k], w[c, k], "o", color=col, ms=3.0, alpha=0.8, mec="none")
            sl = c & (v[:, k] > GMD_SPEED) & (mean[:, k] > GMD_SPEED)
            ax.plot(u[sl, k], w[sl, k], "o", mfc="none", mec="#de2d26", ms=6.0, mew=1.0)
        ax.set_title(f"{lab}: {_metrics_tag(p, fps, idx, up_axis, datum)}", fontsize="medium",
                     loc="left")
        ax.set_ylabel("across (m)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("along the path (m), seen from above")
    handles = [Line2D([], [], color=FOOT_COLORS[0], marker="o", ms=4, lw=0.6, label="left foot"),
               Line2D([], [], color=FOOT_COLORS[1], marker="o", ms=4, lw=0.6, label="right foot"),
               Line2D([], [], color="0.4", marker="o", ls="", ms=3,
                      label=f"in contact (below {100 * GMD_HEIGHT:g} cm above {_datum_name(floor, up_axis)})"),
               Line2D([], [], marker="o", mfc="none", mec="#de2d26", ls="", ms=6,
                      label=f"sliding (in contact, faster than {GMD_SPEED:g} m/s, also over "
                            f"{GMD_WINDOW / GMD_RATE:g} s)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize="small", frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def plot_budget(results: Sequence[Mapping], ax=None, *, budget_ms: float = BUDGET_MS,
                title: str | None = None):
    """Milliseconds per frame against the number of characters.

    Args:
      results: a list of dicts ``{"method": str, "N": int, "median_ms": float, ...}``
        (what ``crowdsync bench --json`` and ``benchmarks/crowd_budget.py`` write); any set
        of methods, each drawn as one line (optional ``"p10_ms"``/``"p90_ms"`` give error
        bars); entries with a missing or non-finite ``median_ms``, or with a ``"kind"``
        other than ``"budget"`` (benchmarks/crowd_budget.py's boundary-mix rows), are
        skipped.
      ax: the ``Axes`` to draw on (default: a new figure's).
      budget_ms: the frame budget line (default 16.7 ms, 60 fps).
      title: the axes title.

    Returns:
      The matplotlib ``Figure``.

    Raises:
      ValueError: an entry without a ``method`` or ``N``.
    """
    fig, ax = _axes(ax, (7, 4.5))
    by = {}
    for i, r in enumerate(results):
        if not isinstance(r, Mapping) or "method" not in r or "N" not in r:
            raise ValueError(f"results[{i}]: expected a dict with 'method' and 'N', got {r!r}")
        ms = r.get("median_ms")
        if ms is None or not np.isfinite(float(ms)) or float(ms) <= 0:
            continue
        if r.get("kind", "budget") != "budget":     # e.g. crowd_budget.py's boundary-mix rows
            continue
        by.setdefault(str(r["method"]), []).append(r)
    markers = "osD^v<>p*h"
    for k, (method, rows) in enumerate(by.items()):
        rows = sorted(rows, key=lambda r: int(r["N"]))
        n = np.array([int(r["N"]) for r in rows], np.float64)
        ms = np.array([float(r["median_ms"]) for r in rows])
        fits = n[ms <= budget_ms]
        note = f" (in budget up to N={int(fits.max()):,})" if fits.size else ""
        line = ax.plot(n, ms, marker=markers[k % len(markers)], lw=1.5, label=method + note)[0]
        if all("p10_ms" in r and "p90_ms" in r for r in rows):
            lo = ms - np.array([float(r["p10_ms"]) for r in rows])
            hi = np.array([float(r["p90_ms"]) for r in rows]) - ms
            ax.errorbar(n, ms, yerr=[np.maximum(lo, 0), np.maximum(hi, 0)], fmt="none",
                        ecolor=line.get_color(), capsize=3, lw=0.8)
    ax.axhline(budget_ms, color="#de2d26", ls="--", lw=1.0, label=f"{budget_ms:.1f} ms (60 fps)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("characters N")
    ax.set_ylabel("ms per frame")
    ax.set_title(title or "crowd step cost per frame")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize="small")
    if not by:
        ax.text(0.5, 0.5, "no results", transform=ax.transAxes, ha="center")
    return fig
