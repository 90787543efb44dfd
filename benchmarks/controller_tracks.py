"""How well the locomotion controller follows JuPedSim tracks: rate limits and root speed.

A JuPedSim hall (``examples/jupedsim_crowd.py``'s ``simulate``: walkers, slow walkers and
runners, some pausing) is sampled at ``--fps``; every agent's positions drive a
:class:`crowdsync.LocomotionController` (``from_simulator`` maps the simulator's (x, y) to
crowdsync's ground) and the crowd engine plays the clips. Two controller configurations
run on the same tracks:

- ``three-state``: stand / walk / run only, no blends, rates in [0.5, 2], the states
  changing at most once a second (the 0.1 controller's configuration: thresholds 0.39
  and 1.97 m/s);
- ``ladder``: the default, the built-in gaits (shuffle 0.35, slow walk 0.7, walk 1.3, jog
  2.0, run 3.0, sprint 4.5 m/s) and half-and-half synchronized blends of neighbours,
  the rate kept in [0.8, 1.25] by the choice of gait (a state that cannot reach the
  speed in that band changes without waiting), clamped to [0.5, 2];
- ``ladder-no-step-turn``: the same without stepping in place to turn (a standing
  character more than 0.6 rad off its direction otherwise steps with the shuffle).

Printed per configuration, over the agent-frames where a locomotion clip plays:

- the share of frames at a rate limit (the rate clamped to ``rate_range`` [0.5, 2]: the
  feet no longer carry the character at the agent's speed), and the share with a rate
  outside [0.8, 1.25] (a clip played visibly too slow or too fast);
- the share of *moving* agent-frames (smoothed agent speed >= ``--moving`` m/s) where the
  animation's root speed is within 10 % of the agent's smoothed speed, (a) the engine's
  played clocks ``Σ w V Δτ / Δt`` frame by frame, (b) the same averaged over 0.5 s
  (within a step the synchronized warp speeds a clip up and down: a foot in stance does
  not care, the root's mean does), (c) the controller's own estimate ``rate × V_blend``.

Living population (``--living``): a hall people walk through (the example's
``simulate_living``: ``--inflow`` agents per second enter by the west door, visit one or
two points, leave by the east door), animated with the example's ``animate_living``: the
crowd and the controller have as many columns as agents are alive at the peak, entering
agents take free columns (``spawn=``), leaving ones free theirs (``despawn=``). Printed
for the ``ladder`` configuration: the figures above over the agents' live frames; the
executables lowered or compiled after the first frame (0: nothing recompiles as agents
come and go); and, on ``--sample`` agents posed over their first ``--window`` seconds on
their (smoothed) tracks, the foot skating of synchronized + support lock against naive +
contact lock (``compare_locks``) and how far the constrained root strays from the track
it follows (max and p95 over the posed frames, and from the raw simulator track, which the
smoothed one lags).

Feet that keep pace (``--stride``): a JuPedSim hall (``--agents``), a social-force corridor
(``social_force``: ``--agents / 5`` agents in two opposing flows, runners to 3.4 m/s, late
entries, early leavers, stops dead at goals) and the shipped sample tracks, each played by
``crowdsync.tracks.play_tracks`` without and with ``pace``; printed, the share of moving 2 s
windows in which the toes' path is within 10 % of the track's (``stride_share``), the toes'
path measured two ways: the clips' root advance ``scale × Σ w V Δτ`` (a captured gait's toes
cover what its root does) and the posed characters' toes (the rotation stage, the blend's own
root motion, each toe's ground path per frame, the two averaged).

Run::

    python benchmarks/controller_tracks.py --agents 300 --seconds 20 --fps 50
    python benchmarks/controller_tracks.py --living --inflow 25 --seconds 100 --fps 25
    python benchmarks/controller_tracks.py --stride --agents 120 --seconds 30 --fps 25
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _example():
    spec = importlib.util.spec_from_file_location("jupedsim_crowd", ROOT / "examples" / "jupedsim_crowd.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


CONFIGS = {
    "three-state": dict(gaits=("walk", "run"), blend=False, rate_band=(0.5, 2.0), thresholds=(0.39, 1.97)),
    "ladder": dict(),
    "ladder-no-step-turn": dict(step_turn=float("inf")),
}


def drive(ground, fps, config, *, progress=False):
    """Runs controller and crowd over ``ground`` (``float[F, N, 2]``, crowdsync's (x, z)).

    Returns per agent and frame: ``clip``, ``weight``, ``motion_time`` ``[N, F, A]``,
    ``rate``, ``smoothed``, ``heading`` ``[N, F]``, and the controller.
    """
    import jax

    import crowdsync as cs
    from crowdsync._engine.controller import LocomotionController

    frames, n = ground.shape[:2]
    lib = cs.builtin_library()
    ctl = LocomotionController(lib, n, **config)
    crowd = cs.Crowd(lib, n, slots=ctl.slots)
    dt = 1.0 / fps
    state, fr = crowd.init(), None
    a = ctl.slots
    out = {k: np.zeros((n, frames, a), np.float32) for k in ("weight", "motion_time")}
    out["clip"] = np.zeros((n, frames, a), np.int32)
    for k in ("rate", "smoothed", "heading"):
        out[k] = np.zeros((n, frames))
    t0 = time.perf_counter()
    for k in range(frames):
        cmds, rate = ctl.update(None, dt, fr, positions=ground[k])
        state, fr = crowd.step(state, cmds, dt, rate)
        clip, w, tau, r = jax.device_get((fr.clip, fr.weight, fr.motion_time, fr.rate))
        out["clip"][:, k], out["weight"][:, k], out["motion_time"][:, k] = clip, w, tau
        out["rate"][:, k] = r
        out["smoothed"][:, k] = ctl.smoothed
        out["heading"][:, k] = ctl.heading
        if progress and (k + 1) % max(1, frames // 10) == 0:
            print(f"{100 * (k + 1) // frames:3d}%", file=sys.stderr)
    out["wall_s"] = time.perf_counter() - t0
    out["controller"] = ctl
    return out


def measure(out, fps, moving_speed):
    """The figures of the module docstring."""
    from crowdsync._engine.controller import blend_speed

    ctl = out["controller"]
    dt = 1.0 / fps
    clip, w, tau = out["clip"].astype(np.int64), out["weight"].astype(np.float64), out["motion_time"]
    cid = np.maximum(clip, 0)
    moving_clip = (clip >= 0) & (ctl.clip_speed[cid] > 1e-3)
    plays = (np.where(moving_clip, w, 0.0).sum(-1) > 1e-3)
    lo, hi = ctl.rate_range
    rate = out["rate"]
    at_limit = (rate <= lo * (1 + 1e-4)) | (rate >= hi * (1 - 1e-4))
    outside = (rate < 0.8 * (1 - 1e-4)) | (rate > 1.25 * (1 + 1e-4))
    v_agent = out["smoothed"]
    moving = v_agent >= moving_speed
    # (a) played clocks.
    same = (clip[:, 1:] == clip[:, :-1]) & (clip[:, 1:] >= 0)
    d = np.mod(tau[:, 1:] - tau[:, :-1], ctl.clip_cycle[cid[:, 1:]])
    played = np.zeros_like(v_agent)
    played[:, 1:] = (np.where(same, w[:, 1:], 0.0) * ctl.clip_speed[cid[:, 1:]] * d / dt).sum(-1) * ctl.scale[:, None]
    # (b) 0.5 s means of both.
    win = max(1, int(round(0.5 * fps)))
    kernel = np.ones(win) / win
    smooth = lambda x: np.apply_along_axis(lambda r: np.convolve(r, kernel, mode="same"), 1, x)  # noqa: E731
    played_m, agent_m = smooth(played), smooth(v_agent)
    # (c) the controller's estimate.
    estimate = rate * blend_speed(w, ctl.clip_speed[cid], ctl.clip_cycle[cid]) * ctl.scale[:, None]
    m = moving.copy()
    m[:, 0] = False
    m_win = m.copy()
    m_win[:, :win], m_win[:, -win:] = False, False

    def within(x, ref, mask):
        return float(np.mean(np.abs(x[mask] - ref[mask]) <= 0.1 * ref[mask])) if mask.any() else float("nan")

    bands = {}
    for a, b in ((0.0, 0.3), (0.3, 0.7), (0.7, 1.6), (1.6, 3.0), (3.0, 6.0)):
        sel = plays & (v_agent >= a) & (v_agent < b)
        bands[f"{a:g}-{b:g} m/s"] = dict(frames=int(sel.sum()),
                                          at_rate_limit=float(at_limit[sel].mean()) if sel.any() else 0.0)
    return {
        "agent_frames": int(rate.size), "locomotion_frames": int(plays.sum()), "moving_frames": int(m.sum()),
        "at_rate_limit_of_locomotion_frames": float(at_limit[plays].mean()),
        "at_rate_limit_of_all_frames": float(at_limit.mean()),
        "rate_outside_0.8_1.25_of_locomotion_frames": float(outside[plays].mean()),
        "within_10pct_played_per_frame": within(played, v_agent, m),
        "within_10pct_played_0.5s": within(played_m, agent_m, m_win),
        "within_10pct_estimate": within(estimate, v_agent, m),
        "rate_min": float(rate[plays].min()) if plays.any() else 1.0,
        "rate_max": float(rate[plays].max()) if plays.any() else 1.0,
        "starts_per_agent_second": float(ctl.starts.sum() / (rate.size / fps)),
        "by_speed": bands,
    }


def living(args) -> dict:
    """``--living``: the figures of the module docstring on a living population."""
    from types import SimpleNamespace

    import crowdsync as cs

    ex = _example()
    fps = args.fps
    t0 = time.perf_counter()
    sim = ex.simulate_living(args.seconds, fps, args.seed, inflow=args.inflow, progress=False)
    sim_s = time.perf_counter() - t0
    anim = ex.animate_living(sim, fps, progress=False)
    ctl = anim["controller"]
    shim = SimpleNamespace(clip_speed=ctl.clip_speed, clip_cycle=ctl.clip_cycle, rate_range=ctl.rate_range,
                           scale=anim["scale"], starts=ctl.starts)
    live = sim["alive"].T
    r = measure(dict(anim, controller=shim), fps, args.moving)
    # (measure's per-agent-frame shares count dead frames as not moving and not playing;
    # its "all frames" and starts per agent-second are over live agent-frames here.)
    r["at_rate_limit_of_all_frames"] = float(
        ((anim["rate"] <= ctl.rate_range[0] * (1 + 1e-4)) | (anim["rate"] >= ctl.rate_range[1] * (1 - 1e-4)))[live].mean())
    r["agent_frames"] = int(live.sum())
    r["starts_per_agent_second"] = float(ctl.starts.sum() / (live.sum() / fps))
    m = live.shape[0]
    r.update(agents_seen=m, peak_alive=sim["peak"], capacity=anim["capacity"], recompiles=anim["recompiles"],
             crowd_ms_per_frame=anim["ms_per_frame"], controller_ms_per_frame=anim["controller_ms_per_frame"],
             simulation_s=sim_s, columns_if_one_per_agent=m)
    # Posing a sample over its first --window seconds (agents alive at least that long).
    L = int(round(args.window * fps))
    first = live.argmax(axis=1)
    long = np.flatnonzero(live.sum(axis=1) >= L)
    rng = np.random.default_rng(args.seed)
    who = np.sort(rng.choice(long, size=min(args.sample, long.size), replace=False))
    crop = lambda x: np.stack([x[i, first[i]:first[i] + L] for i in who])  # noqa: E731
    sub = {k: crop(anim[k]) for k in ("clip", "motion_time", "weight", "neutral", "rate", "support")}
    req = crop(anim["requested"])
    sub["requested"] = np.where(req >= 0, req - first[who][:, None, None], -1)
    sub.update(library=anim["library"], controller=ctl, scale=anim["scale"][who])
    ground, _ = cs.tracks.from_simulator(np.nan_to_num(sim["pos"]))
    raw_p = np.stack([ground[first[i]:first[i] + L, i] for i in who], axis=1)       # [L, S, 2]
    head = np.stack([anim["heading"][i, first[i]:first[i] + L] for i in who], axis=1)
    smooth_p, _ = ex.smooth_tracks(raw_p, head, fps, ctl.smoothing)   # (the controller's heading is smooth)
    ids = np.arange(who.size)
    feet = cs.motion.builtin_motions()["walk"].feet
    norm = anim["library"].clips[0].poses
    legs = cs.pose.make_leg_joints(norm.feet, norm.parents)
    variants = {}
    for track_name, (tp, th) in (("smoothed", (smooth_p, head)), ("raw", (raw_p, head))):
        posed = {v: ex.pose_on_tracks(sub, (tp, th), ids, fps, naive=(v == "naive")) for v in ("sync", "naive")}
        for prm_name, prm in (("default", None),
                              ("max_drift 5 cm", cs.pose.ConstraintParams(max_drift=0.05 / float(ctl.scale[0])))):
            locks = cs.pose.compare_locks(posed["sync"], sub["support"], posed["naive"], legs, dt=1.0 / fps,
                                     scale=sub["scale"], feet=feet, params=prm)
            table = cs.pose.lock_table(locks)
            con = locks["synchronized"]["lock"]["positions"]
            root = tp.transpose(1, 0, 2) + (con[:, :, 0] - posed["sync"][:, :, 0])[..., [0, 2]]
            d_follow = np.linalg.norm(root - tp.transpose(1, 0, 2), axis=-1)
            d_raw = np.linalg.norm(root - raw_p.transpose(1, 0, 2), axis=-1)
            variants[f"{track_name} tracks, {prm_name}"] = dict(
                constraints=table,
                root_from_followed_track_m=dict(max=float(d_follow.max()), p95=float(np.percentile(d_follow, 95))),
                root_from_raw_track_m=dict(max=float(d_raw.max()), p95=float(np.percentile(d_raw, 95))))
    r.update(sample=int(who.size), window_s=args.window, posed=variants)
    return r


def social_force(seconds, fps, seed, *, agents=60):
    """A second simulator: a social-force corridor (Helbing-Molnar forces, NumPy).

    Two opposing flows along a 40 m x 8 m corridor, a tenth of the agents runners (2.6 to
    3.4 m/s desired), the rest walkers (0.9 to 1.5 m/s); agents enter over the first half
    (late entries), a third stop dead at a goal mid-way for a few seconds, a quarter leave
    early (their track ends at a random time). Returns ``(agent, time, x, y)`` sample rows
    in the simulator's frame (z up), as a simulator's CSV holds them.
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / fps
    frames = int(round(seconds * fps))
    side = rng.integers(0, 2, agents) * 2 - 1                        # +1 walks +x, -1 walks -x
    runner = rng.random(agents) < 0.1
    v0 = np.where(runner, rng.uniform(2.6, 3.4, agents), rng.uniform(0.9, 1.5, agents))
    enter = rng.uniform(0.0, seconds / 2, agents)
    leave = np.where(rng.random(agents) < 0.25, enter + rng.uniform(0.3, 0.8, agents) * seconds, np.inf)
    stop_at = np.where(rng.random(agents) < 1 / 3, rng.uniform(-5.0, 5.0, agents), np.nan)
    stop_for = rng.uniform(2.0, 5.0, agents)
    pos = np.stack([-20.0 * side, rng.uniform(-3.5, 3.5, agents)], axis=1)
    vel = np.zeros((agents, 2))
    stopped_until = np.full(agents, -np.inf)
    rows = []
    for k in range(frames):
        t = k * dt
        live = (t >= enter) & (t < leave) & (np.abs(pos[:, 0]) <= 20.5)
        goal_dir = np.stack([side.astype(float), -0.3 * pos[:, 1] / 4.0], axis=1)
        goal_dir /= np.linalg.norm(goal_dir, axis=1, keepdims=True)
        reach = np.isfinite(stop_at) & (np.abs(pos[:, 0] - stop_at) < 0.2) & (stopped_until == -np.inf)
        stopped_until[reach] = t + stop_for[reach]
        holding = t < stopped_until
        desired = np.where(holding[:, None], 0.0, v0[:, None] * goal_dir)
        force = (desired - vel) / 0.5
        d = pos[:, None] - pos[None, :]
        dist = np.linalg.norm(d, axis=-1) + np.eye(agents) * 1e9
        push = 2.0 * np.exp((0.6 - dist) / 0.3)[..., None] * d / dist[..., None]
        force += np.where((live[:, None] & live[None, :])[..., None], push, 0.0).sum(1)
        force[:, 1] += 2.0 * (np.exp((-4.0 - pos[:, 1]) / 0.3) - np.exp((pos[:, 1] - 4.0) / 0.3))
        vel = np.where(live[:, None], vel + force * dt, 0.0)
        vel = np.where(holding[:, None], 0.0, vel)               # stopping dead at the goal
        sp = np.linalg.norm(vel, axis=1, keepdims=True)
        vel = np.where(sp > 1.3 * v0[:, None], vel * 1.3 * v0[:, None] / np.maximum(sp, 1e-9), vel)
        pos = np.where(live[:, None], pos + vel * dt, pos)
        for i in np.flatnonzero(live):
            rows.append((i, round(t, 6), pos[i, 0], pos[i, 1]))
    a = np.array(rows)
    return a[:, 0].astype(np.int64), a[:, 1], a[:, 2], a[:, 3]


def stride(args) -> dict:
    """``--stride``: feet that keep pace, on two simulators' crowds, before and after ``pace``."""
    import crowdsync as cs
    from crowdsync.tracks import stride_advance, stride_share

    fps = args.fps
    sim = _example().simulate(args.agents, args.seconds, fps, args.seed, progress=False)
    f, n = sim["pos"].shape[:2]
    grid = np.repeat(np.arange(f)[:, None] / fps, n, axis=1)
    ids = np.repeat(np.arange(n)[None, :], f, axis=0)
    crowds = {"JuPedSim hall": cs.tracks.tracks_from_samples(ids.ravel(), grid.ravel(), sim["pos"][..., 0].ravel(),
                                                             sim["pos"][..., 1].ravel(), where="jupedsim")}
    crowds["social-force corridor"] = cs.tracks.tracks_from_samples(
        *social_force(args.seconds, fps, args.seed, agents=max(20, args.agents // 5)), where="social force")
    crowds["shipped sample"] = cs.tracks.read_tracks(cs.samples.path("tracks"))     # 25 Hz, whatever --fps
    rig = cs.pose.make_rig_library(cs.builtin_library())
    out = {}
    for name, tracks in crowds.items():
        r = {"agents": tracks.num_agents, "frames": tracks.num_frames, "dt": tracks.dt}
        for pace in (False, True):
            t0, c0 = time.perf_counter(), time.process_time()
            play = cs.tracks.play_tracks(tracks, pace=pace)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            ctl = play.controller
            adv = stride_advance(play.frames, ctl.clip_speed, ctl.clip_cycle, play.scale)
            # The posed toes (rotation stage, the blend's own root motion): each toe's ground path.
            _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(ctl.slots, tracks.num_agents), play.frames,
                                          tracks.dt, scale=play.scale.astype(np.float32))
            toes = np.asarray(pose.positions, np.float64)[:, :, [rig.feet.left_toe, rig.feet.right_toe]][..., [0, 2]]
            step = np.linalg.norm(np.diff(toes, axis=0), axis=-1).mean(-1)
            posed = np.concatenate([np.zeros((1, step.shape[1])), step])
            lo, hi = ctl.rate_range
            plays = tracks.alive & (play.frames.clip >= 0).any(-1)
            r["pace" if pace else "before"] = dict(
                clip_advance=stride_share(tracks, adv), posed_toes=stride_share(tracks, posed),
                at_rate_limit=float(((play.frames.rate <= lo * (1 + 1e-4)) | (play.frames.rate >= hi * (1 - 1e-4)))[plays].mean()),
                track_speed_max=float(play.speed.max()), play_wall_s=wall, play_cpu_s=cpu)
        out[name] = r
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=300, help="pedestrians (default 300)")
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--fps", type=float, default=50.0, help="frame rate dividing 100 (default 50)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--moving", type=float, default=0.3, help="moving frames: smoothed speed >= this, m/s (default 0.3)")
    p.add_argument("--configs", default="three-state,ladder",
                   help=f"comma-separated, of {', '.join(CONFIGS)} (default three-state,ladder)")
    p.add_argument("--json", type=pathlib.Path, help="also write the figures here")
    p.add_argument("--living", action="store_true", help="agents entering and leaving (module docstring)")
    p.add_argument("--inflow", type=float, default=30.0, help="--living: agents entering per second (default 30)")
    p.add_argument("--sample", type=int, default=24, help="--living: agents posed (default 24)")
    p.add_argument("--window", type=float, default=8.0, help="--living: seconds posed per agent (default 8)")
    p.add_argument("--stride", action="store_true",
                   help="feet that keep pace: the toes' path over 2 s against the track's, on a JuPedSim hall "
                        "(--agents) and a social-force corridor (--agents / 5), without and with play_tracks' pace")
    p.add_argument("--quick", action="store_true",
                   help="20 agents for 4 s; --living: 4 agents/s for 12 s, 4 posed over 4 s; --stride: 20 "
                        "agents for 12 s")
    args = p.parse_args(argv)
    if args.quick:
        args.agents, args.seconds = 20, 4.0
        if args.living:
            args.inflow, args.seconds, args.sample, args.window = 4.0, 12.0, 4, 4.0
        if args.stride:
            args.seconds = 12.0
    try:
        import jupedsim  # noqa: F401
    except ImportError:
        print("controller_tracks: jupedsim is not installed: pip install --no-deps 'jupedsim<2' && "
              "pip install shapely deprecated wrapt", file=sys.stderr)
        return 1
    import crowdsync as cs

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from crowdsync._xla import machine

    if args.stride:
        r = stride(args)
        print(f"controller_tracks --stride: {args.seconds:g} s at {args.fps:g} fps (seed {args.seed}); share of "
              f"moving 2 s windows whose toes' path is within 10 % of the track's (clip root advance | posed toes), "
              f"before -> with pace:")
        for name, v in r.items():
            b, a = v["before"], v["pace"]
            print(f"  {name}: {v['agents']} agents; {100 * b['clip_advance']['share']:.1f} % | "
                  f"{100 * b['posed_toes']['share']:.1f} % -> {100 * a['clip_advance']['share']:.1f} % | "
                  f"{100 * a['posed_toes']['share']:.1f} % of {a['clip_advance']['windows']} windows; rate at a "
                  f"limit {100 * a['at_rate_limit']:.2f} % of the locomotion frames; track speed up to "
                  f"{a['track_speed_max']:.2f} m/s; play_tracks {a['play_wall_s']:.1f} s wall, {a['play_cpu_s']:.1f} s CPU")
            for band, x in a["posed_toes"]["by_speed"].items():
                print(f"    {band} m/s: posed toes within 10 % on {100 * x['share']:.1f} % of {x['windows']} windows")
        r["machine"] = machine()
        if args.json:
            args.json.write_text(json.dumps(r, indent=2, default=float) + "\n")
        return 0
    if args.living:
        r = living(args)
        r["machine"] = machine()
        print(f"controller_tracks --living: JuPedSim hall, {args.inflow:g} agents/s in and out, "
              f"{args.seconds:g} s at {args.fps:g} fps (seed {args.seed}): {r['agents_seen']} agents seen, "
              f"peak {r['peak_alive']} alive, {r['capacity']} columns (not {r['columns_if_one_per_agent']}); "
              f"crowd step {r['crowd_ms_per_frame']:.2f} ms/frame, controller {r['controller_ms_per_frame']:.2f} "
              f"ms/frame; executables compiled after the first frame: {r['recompiles']}")
        print(f"  ladder at a rate limit: {100 * r['at_rate_limit_of_locomotion_frames']:.2f} % of "
              f"{r['locomotion_frames']} locomotion frames ({100 * r['at_rate_limit_of_all_frames']:.2f} % of all "
              f"{r['agent_frames']} live agent-frames); outside [0.8, 1.25]: "
              f"{100 * r['rate_outside_0.8_1.25_of_locomotion_frames']:.1f} %")
        print(f"  root speed within 10 % of the agent's on {r['moving_frames']} moving frames: played clocks "
              f"{100 * r['within_10pct_played_per_frame']:.1f} % per frame, {100 * r['within_10pct_played_0.5s']:.1f} % "
              f"over 0.5 s; estimate {100 * r['within_10pct_estimate']:.1f} %")
        print(f"  {r['sample']} agents posed over their first {r['window_s']:g} s; GMD at y = 0 | at the "
              f"lowest toe, planted-foot slide; the constrained root's distance from the track it follows "
              f"and from the raw simulator track (max, p95):")
        for vname, v in r["posed"].items():
            f, w = v["root_from_followed_track_m"], v["root_from_raw_track_m"]
            print(f"   {vname}: root from its track max {100 * f['max']:.1f} cm, p95 {100 * f['p95']:.1f} cm; "
                  f"from the raw track max {100 * w['max']:.1f} cm, p95 {100 * w['p95']:.1f} cm")
            for name, row in v["constraints"].items():
                if isinstance(row, dict) and "lock" in name:
                    print(f"     {name:<28} {row['ratio_y0']:.4f} | {row['ratio_window']:.4f}  "
                          f"slide {row['slide_cm_s']:.2f} cm/s")
        if args.json:
            args.json.write_text(json.dumps(r, indent=2, default=float) + "\n")
        return 0
    sim = _example().simulate(args.agents, args.seconds, args.fps, args.seed, progress=False)
    ground, _ = cs.tracks.from_simulator(sim["pos"])
    res = {"agents": args.agents, "seconds": args.seconds, "fps": args.fps, "seed": args.seed,
           "moving_speed": args.moving, "machine": machine(), "configs": {}}
    print(f"controller_tracks: JuPedSim hall, {args.agents} agents, {args.seconds:g} s at {args.fps:g} fps "
          f"(seed {args.seed}); moving = smoothed speed >= {args.moving:g} m/s")
    for name in args.configs.split(","):
        out = drive(ground, args.fps, CONFIGS[name])
        r = measure(out, args.fps, args.moving)
        r["wall_s"] = out["wall_s"]
        res["configs"][name] = r
        print(f"  {name:12s} at a rate limit: {100 * r['at_rate_limit_of_locomotion_frames']:5.1f} % of "
              f"{r['locomotion_frames']} locomotion frames ({100 * r['at_rate_limit_of_all_frames']:.1f} % of all "
              f"{r['agent_frames']}); outside [0.8, 1.25]: "
              f"{100 * r['rate_outside_0.8_1.25_of_locomotion_frames']:.1f} %; rate in [{r['rate_min']:.2f}, "
              f"{r['rate_max']:.2f}]")
        print(f"  {'':12s} root speed within 10 % of the agent's on {r['moving_frames']} moving frames: "
              f"played clocks {100 * r['within_10pct_played_per_frame']:.1f} % per frame, "
              f"{100 * r['within_10pct_played_0.5s']:.1f} % over 0.5 s; estimate {100 * r['within_10pct_estimate']:.1f} %")
        print(f"  {'':12s} at a rate limit by agent speed: " + ", ".join(
            f"{k} {100 * v['at_rate_limit']:.1f} % of {v['frames']}" for k, v in r["by_speed"].items()))
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
