"""``crowdsync animate-tracks``: a simulator's tracks in, the play table, metrics and plots out."""

from __future__ import annotations

import json
import pathlib
import sys

import numpy as np


def add_parser(sub, positive_float) -> None:
    """Adds the ``animate-tracks`` subcommand to the ``crowdsync`` parser's subparsers."""
    t = sub.add_parser(
        "animate-tracks", help="animate agents' tracks (CSV or JuPedSim SQLite) and write what to play",
        description="Read agents' tracks (a CSV with columns agent,time,x,y[,heading] in the "
                    "simulator's ground frame, z up; or a JuPedSim .sqlite trajectory file), drive "
                    "the locomotion controller and the crowd engine with the built-in gaits, and "
                    "write play.csv (per agent and frame: clip, motion time, weight, rate, neutral "
                    "weight, support, footsteps), metrics.json and speeds.png into the output folder, "
                    "and the chosen agents as BVH files (agent_ID.bvh, each over the frames it is "
                    "present) and one glTF file (crowd.glb, each agent hidden before it enters and "
                    "after it leaves; with --format usd also crowd.usd, the same in USD), their roots on the tracks and their planted feet held by the "
                    "support constraints, with agents.csv giving each agent's files, first and last "
                    "frame and time. Each character faces where its agent goes (planned from the "
                    "whole track) and turns no faster than a person. What reading found is printed "
                    "one line per treatment and counted in metrics.json (input): times snapped to the "
                    "grid, jumps beyond --max-speed and gaps longer than --fill-gap split the agent, "
                    "shorter gaps filled, one-sample spikes, one-sample agents, repeated rows and non-finite "
                    "rows dropped, "
                    "far coordinates re-centred (the files add the origin back).")
    t.add_argument("tracks", type=pathlib.Path, metavar="TRACKS",
                   help="a tracks table (.csv or any text table: comma, semicolon, tab or space separated; "
                        ".parquet with pyarrow), or a JuPedSim .sqlite/.db trajectory file")
    t.add_argument("--columns", default=None, metavar="ROLE=NAME,...",
                   help="which columns hold what, e.g. agent=pedestrianId,time=simTime,x=startX,y=startY "
                        "(roles: agent, time or frame, x, y, heading, heading_x, heading_y; default: "
                        "agent,time,x,y,heading or the names JuPedSim, Vadere, Menge and PySocialForce "
                        "dumps use)")
    t.add_argument("--time-tolerance", type=float, default=0.25, metavar="STEPS",
                   help="snap sample times to the grid when within this fraction of a step (default 0.25); "
                        "a time further off is refused")
    t.add_argument("--max-speed", type=positive_float, default=12.0, metavar="M/S",
                   help="a jump faster than this between two samples splits the agent in two (default 12)")
    t.add_argument("--fill-gap", type=float, default=0.25, metavar="S",
                   help="fill missing samples inside a track over at most S seconds by interpolation; a "
                        "longer gap splits the agent (default 0.25)")
    t.add_argument("--out", type=pathlib.Path, default=pathlib.Path("crowdsync-tracks"), metavar="DIR",
                   help="output folder, created if needed (default ./crowdsync-tracks)")
    t.add_argument("--dt", type=_seconds(positive_float), default=None, metavar="S",
                   help="the tracks' time step in seconds, e.g. 0.04 or 1/25 (default: inferred from the "
                        "median step between sample times; with a frame column, the seconds per frame)")
    t.add_argument("--use-headings", action="store_true",
                   help="face the file's headings while walking too, instead of the direction of travel "
                        "(standing agents face them anyway, where given)")
    t.add_argument("--agents", nargs="+", default=["all"], metavar="ID",
                   help="agent ids to export as animation files, or all (default all; they are posed "
                        "and written in chunks, so memory stays bounded)")
    t.add_argument("--format", nargs="+", choices=("bvh", "gltf", "usd", "glb", "none"), default=None,
                   help="animation files to write (default bvh and gltf; gltf needs pygltflib, "
                        "pip install \"crowdsync[export]\", and writes crowd.glb, a skeleton per agent; glb "
                        "writes <agent>.glb per agent, its own frames only, for crowds too large to import "
                        "as one file; "
                        "usd writes crowd.usd, UsdSkel with one shared "
                        "skeleton and each agent invisible outside its span, and needs usd-core, "
                        "pip install \"crowdsync[usd]\"; none: only the table, metrics and plot)")
    t.add_argument("--raw", action="store_true",
                   help="export the synchronized blend without the support constraints (planted feet)")
    t.add_argument("--root-tolerance", type=float, default=0.05, metavar="M",
                   help="keep each exported root within M metres of its track while the planted "
                        "feet are held (the legs' IK absorbs the rest; default 0.05)")
    t.add_argument("--quiet", action="store_true",
                   help="no progress on stderr (the progress line shows on a terminal only)")


def _seconds(positive_float):
    """``--dt``'s type: seconds as a number or a fraction (``1/30``)."""
    def parse(text: str) -> float:
        num, slash, den = text.partition("/")
        if slash:
            return positive_float(num) / positive_float(den)
        return positive_float(text)
    parse.__name__ = "seconds"
    return parse


def _read(args):
    from .. import tracks as T

    path = args.tracks
    checks = dict(time_tolerance=args.time_tolerance, max_speed=args.max_speed, fill_gap=args.fill_gap)
    if path.suffix.lower() in (".sqlite", ".db", ".sqlite3"):
        return T.read_jupedsim(path, **checks)
    try:
        return T.read_tracks(path, dt=args.dt, columns=args.columns, **checks)
    except ImportError as e:
        raise ValueError(str(e)) from None


def _facing(tracks, play):
    """Turn-per-frame and first-facing figures: the characters' headings against the tracks'."""
    alive = tracks.alive
    h = play.heading
    both = alive[1:] & alive[:-1]
    turn = np.where(both, np.abs(np.mod(np.diff(h, axis=0) + np.pi, 2 * np.pi) - np.pi), 0.0)
    step = np.degrees(turn.max(0)) if turn.size else np.zeros(tracks.num_agents)
    # The first facing against the direction of each agent's first 0.5 s (where it moves 15 cm).
    first = np.argmax(alive, 0)
    cols = np.arange(tracks.num_agents)
    d = tracks.position[np.minimum(first + max(1, int(round(0.5 / tracks.dt))), tracks.num_frames - 1), cols] \
        - tracks.position[first, cols]
    moves = np.hypot(d[:, 0], d[:, 1]) > 0.15
    err = np.degrees(np.abs(np.mod(h[first, cols] - np.arctan2(d[:, 0], d[:, 1]) + np.pi, 2 * np.pi) - np.pi))
    return {"agents_turning_over_30deg_in_a_frame": int((step > 30.0).sum()),
            "turn_max_deg_per_frame": float(step.max()) if step.size else 0.0,
            "first_facing_error_p95_deg": float(np.percentile(err[moves], 95)) if moves.any() else 0.0,
            "agents_moving_at_entry": int(moves.sum())}


def run(args) -> int:
    from .. import export
    from .. import tracks as T
    from .._engine.controller import blend_speed
    from ..motion import builtin_library

    path = args.tracks
    tracks = _read(args)
    report = tracks.report
    for line in report.messages:
        print(f"animate-tracks: {line}", file=sys.stderr)
    if np.any(np.asarray(tracks.origin) != 0):
        ox, oz = (float(v) for v in tracks.origin)
        print(f"animate-tracks: coordinates re-centred on the origin x {ox:.3f}, y {-oz:.3f} (simulator frame) "
              "before float32; the files add it back", file=sys.stderr)

    from .demo.progress import StageProgress

    cols = _chosen(args, tracks)
    formats = _export_formats(args)
    work = tracks.num_frames * (len(cols) if formats else 0)
    bar = StageProgress("animate-tracks", {"sync": tracks.num_frames * tracks.num_agents, "pose": work,
                                           "lock": work if not args.raw else 0, "write": work},
                        enabled=not args.quiet)
    lib = builtin_library()
    play = T.play_tracks(tracks, lib, use_headings=args.use_headings,
                         progress=lambda k, f: bar.update("sync", k, f))
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    numeric = tracks.agent.dtype.kind in "iu"
    # play.csv's agent column is an integer: the id where ids are integers, else the agent's
    # row in agents.csv (which names it).
    rows = export.write_play_table(out / "play.csv", lib, play.frames, tracks.dt,
                                   agents=tracks.agent if numeric else np.arange(tracks.num_agents),
                                   alive=tracks.alive, start_time=float(tracks.time[0] - tracks.dt))
    ctl = play.controller
    fr = play.frames
    clip = fr.clip.astype(np.int64)
    cid = np.maximum(clip, 0)
    w = np.where(clip >= 0, fr.weight.astype(np.float64), 0.0)
    anim_v = fr.rate * blend_speed(w, ctl.clip_speed[cid], ctl.clip_cycle[cid]) * play.scale[None, :]
    alive = tracks.alive
    plays = alive & (np.where(ctl.clip_speed[cid] > 1e-3, w, 0.0).sum(-1) > 1e-3)
    lo, hi = ctl.rate_range
    at_limit = (fr.rate <= lo * (1 + 1e-4)) | (fr.rate >= hi * (1 - 1e-4))
    blo, bhi = ctl.rate_band
    outside = (fr.rate < blo * (1 - 1e-4)) | (fr.rate > bhi * (1 + 1e-4))
    moving = alive & (play.speed >= 0.3)
    within = np.abs(anim_v - play.speed) <= 0.1 * play.speed

    def share(x, m):
        return float(x[m].mean()) if m.any() else 0.0

    metrics = {
        "tracks": str(path), "input": _input(report), "facing": _facing(tracks, play),
        "agents": tracks.num_agents, "frames": tracks.num_frames, "dt": tracks.dt,
        "alive_agent_frames": int(alive.sum()), "play_table_rows": rows,
        "rate_at_limit_share": share(at_limit, plays), "rate_outside_band_share": share(outside, plays),
        "rate_range": list(ctl.rate_range), "rate_band": list(ctl.rate_band),
        "root_speed_within_10pct_share": share(within, moving),
        "state_share": {name: share(play.state == i, alive) for i, name in enumerate(ctl.state_names)},
        # Feet that keep pace: moving 2 s windows whose strides (the clips' root advance) go
        # within 10 % of the track's path.
        "stride": T.stride_share(tracks, T.stride_advance(fr, ctl.clip_speed, ctl.clip_cycle, play.scale)),
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    import matplotlib.pyplot as plt

    t = tracks.time
    busiest = np.argsort(-(moving.sum(0)))[:3]
    fig, axes = plt.subplots(len(busiest) + 1, 1, figsize=(10, 2.6 * (len(busiest) + 1)), constrained_layout=True)
    for ax, i in zip(axes, busiest):
        a = alive[:, i]
        ax.plot(t[a], play.speed[a, i], color="k", lw=1.2, label="agent speed (smoothed)")
        ax.plot(t[a], anim_v[a, i], color="tab:blue", lw=1.0, label="animation root speed (rate × blend)")
        ax.set_ylabel("m/s")
        ax.set_title(f"agent {tracks.agent[i]}")
        ax.legend(fontsize="small")
    r = fr.rate[plays]
    axes[-1].hist(r, bins=60, range=(lo, hi), color="tab:gray")
    for x in (blo, bhi):
        axes[-1].axvline(x, color="tab:red", lw=1)
    axes[-1].set_xlabel("playback rate (red: the band the gaits keep to)")
    axes[-1].set_ylabel("agent-frames")
    fig.savefig(out / "speeds.png", dpi=90)
    plt.close(fig)
    print(f"animate-tracks: {tracks.num_agents} agents, {tracks.num_frames} frames of {tracks.dt:g} s; "
          f"rate at a limit on {100 * metrics['rate_at_limit_share']:.1f} % of the locomotion frames, outside "
          f"[{blo:g}, {bhi:g}] on {100 * metrics['rate_outside_band_share']:.1f} %; root speed within 10 % on "
          f"{100 * metrics['root_speed_within_10pct_share']:.1f} % of the moving frames; strides within 10 % of "
          f"the track over 2 s on {100 * (metrics['stride']['share'] or 0):.1f} % of {metrics['stride']['windows']} "
          "moving windows")
    print(f"  wrote {out}/: play.csv ({rows} rows) metrics.json speeds.png")
    try:
        written = _export(args, lib, tracks, play, out, cols, formats, bar)
    finally:
        bar.close()
    if written:
        print(f"  wrote {out}/: " + _listing(written))
    return 0


def _listing(paths, most: int = 6) -> str:
    """The files' names; a run of more than ``most`` files of one type as its count, first and last."""
    groups: dict[str, list[str]] = {}
    for p in paths:
        groups.setdefault(p.suffix.lower(), []).append(p.name)
    out = []
    for suffix, names in groups.items():
        if len(names) > most:
            out.append(f"{len(names)} {suffix.lstrip('.').upper()} files ({names[0]} ... {names[-1]})")
        else:
            out.extend(names)
    return " ".join(out)


def _input(report) -> dict:
    """metrics.json's record of what reading found and did."""
    d = report.as_dict()
    return {"rows": d["rows"], "agents_in_file": d["agents_in"], "agents": d["agents"], "dt": d["dt"],
            "dt_from": d["dt_from"], "time_snap_max_steps": d["time_snap_max"], "origin": d["origin"],
            "nonfinite_dropped": d["nonfinite_dropped"], "duplicates_dropped": d["duplicates_dropped"],
            "spikes_dropped": d["spikes_dropped"],
            "teleports_split": d["teleports_split"], "gaps_filled": d["gaps_filled"],
            "gaps_split": d["gaps_split"], "one_sample_dropped": d["one_sample_dropped"],
            "columns": d["columns"], "messages": d["messages"]}


def _export_formats(args) -> tuple[str, ...]:
    if args.format is not None:
        return () if "none" in args.format else tuple(dict.fromkeys(args.format))
    try:
        import pygltflib  # noqa: F401
    except ImportError:
        print('animate-tracks: no pygltflib, so no crowd.glb (pip install "crowdsync[export]")', file=sys.stderr)
        return ("bvh",)
    return ("bvh", "gltf")


def _chosen(args, tracks) -> list[int]:
    """The columns of the agents ``--agents`` names (all by default)."""
    if args.agents == ["all"]:
        return list(range(tracks.num_agents))
    index = {str(a): i for i, a in enumerate(tracks.agent)}
    missing = [a for a in args.agents if a not in index]
    if missing:
        raise ValueError(f"--agents: no agent {missing[0]} in {args.tracks} (its ids run "
                         f"{tracks.agent[0]}..{tracks.agent[-1]}, {tracks.num_agents} agents)")
    return sorted({index[a] for a in args.agents})


def _export(args, lib, tracks, play, out, cols, formats, bar) -> list[pathlib.Path]:
    """The chosen agents as BVH/glTF files, roots on their tracks, planted feet held."""
    from ..export import export_characters

    if not formats:
        return []
    alive = tracks.alive
    spans = []
    for c in cols:
        k = np.flatnonzero(alive[:, c])
        spans.append((int(k[0]), int(k[-1]) + 1))
    fr = play.frames
    chosen = type("Frames", (), {name: np.asarray(getattr(fr, name))[:, cols]
                                 for name in ("clip", "motion_time", "weight", "neutral", "neutral_time",
                                              "rate", "support")})()
    say = (lambda m: None) if args.quiet else (lambda m: bar.message(f"animate-tracks: {m}"))
    return export_characters(lib, chosen, tracks.dt, out, names=[f"agent_{tracks.agent[c]}" for c in cols],
                             scale=play.scale[cols], root_xz=tracks.position[:, cols],
                             origin=tracks.origin, start_time=float(tracks.time[0]),
                             agents=[str(tracks.agent[c]) for c in cols], index=True,
                             heading=play.heading[:, cols], spans=spans, formats=formats,
                             constraints=not args.raw, slots=play.controller.slots,
                             root_tolerance=args.root_tolerance, say=say, progress=bar.update)
