"""JuPedSim pedestrians animated by crowdsync: simulator trajectories in, foot skating out.

A JuPedSim simulation (``jupedsim<2``, CPU, no GUI dependencies needed) moves a few hundred
pedestrians through a 24 x 16 m hall: walkers, slow walkers and runners heading for random
targets, some of them stopping for a while. Their speeds drive a
:class:`crowdsync.LocomotionController` (smoothing, hysteresis, stand / walk /
run commands, playback rates) and the crowd engine animates them with the built-in clips.
Each sampled character is then posed on the simulator's own trajectory (root position and
heading from JuPedSim, legs from the blended clips), synchronized and as a naive
crossfade (the same weights and rates, each clip at its own clock from its start
request), and the feet are measured with the GMD foot-skating ratio and the mean sliding
speed (20 fps, floor y = 0). Two tracks are measured: the raw one (a first-order model
stops an agent dead, which no animation can follow without sliding) and the same
filtered with the controller's smoothing time constant (the character follows its agent
about 0.25 s behind, moving as fast as the speed the controller matches).

Install JuPedSim without its visualizer's 1.2 GB of GUI dependencies (its own dependencies
first, then JuPedSim alone, so that pip has nothing to complain about)::

    pip install shapely "deprecated~=1.2.18" wrapt && pip install --no-deps "jupedsim<2"

Run::

    python examples/jupedsim_crowd.py --agents 300 --seconds 20 --out jupedsim-report

It writes ``feet.png`` (one agent's feet, synchronized and not, the paper's Figure 12),
``skating.png`` (every sampled agent), ``speeds.png`` (one agent's simulator speed, its
smoothed speed, the animation's root speed and its state), ``tracks.png`` (top view,
coloured by locomotion state) and ``metrics.json``, and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np


def simulate(agents: int, seconds: float, fps: float, seed: int, *, progress: bool = True):
    """Runs JuPedSim and samples every agent at ``fps``.

    Returns:
      ``dict(pos=float64[F, N, 2], heading=float64[F, N], speed=float64[F, N],
      desired=float64[N])``: positions (m), headings (rad, crowdsync's convention: ``+Z``,
      here the simulator's ``+y``, is heading 0), backward-difference speeds (m/s).
    """
    import jupedsim as jps
    import shapely

    dt_sim = 0.01
    stride = int(round(1.0 / (fps * dt_sim)))
    if abs(stride * fps * dt_sim - 1.0) > 1e-9:
        raise ValueError(f"--fps: {fps} must divide 100 (JuPedSim steps are 0.01 s), e.g. 25 or 50")
    rng = np.random.default_rng(seed)
    width, depth = 24.0, 16.0
    area = shapely.box(0.0, 0.0, width, depth)
    sim = jps.Simulation(model=jps.CollisionFreeSpeedModel(), geometry=area, dt=dt_sim)
    stage = sim.add_direct_steering_stage()
    journey = sim.add_journey(jps.JourneyDescription([stage]))
    start = jps.distribute_by_number(polygon=shapely.box(1.0, 1.0, width - 1.0, depth - 1.0),
                                     number_of_agents=agents, distance_to_agents=0.6,
                                     distance_to_polygon=0.3, seed=seed)
    kind = rng.choice(3, size=agents, p=[0.2, 0.65, 0.15])       # slow, walker, runner
    desired = np.where(kind == 0, rng.normal(0.8, 0.1, agents),
                       np.where(kind == 1, rng.normal(1.35, 0.15, agents), rng.uniform(2.8, 4.2, agents)))
    desired = np.clip(desired, 0.5, 4.5)
    ids = []
    for p, v in zip(start, desired):
        ids.append(sim.add_agent(jps.CollisionFreeSpeedModelAgentParameters(
            position=p, journey_id=journey, stage_id=stage, desired_speed=float(v),
            radius=0.2, time_gap=0.6 if v > 2.5 else 1.0)))
    column = {aid: i for i, aid in enumerate(ids)}
    low, high = np.array([1.0, 1.0]), np.array([width - 1.0, depth - 1.0])
    target = rng.uniform(low, high, (agents, 2))
    for a in sim.agents():
        a.target = tuple(target[column[a.id]])
    # Pauses: each agent stops for 1.5-4 s at a random time, some twice.
    pause_at = rng.uniform(1.0, seconds, (agents, 2))
    pause_len = rng.uniform(1.5, 4.0, (agents, 2))
    pause_at[rng.random(agents) < 0.5, 1] = np.inf
    frames = int(round(seconds * fps))
    pos = np.zeros((frames, agents, 2))
    ori = np.zeros((frames, agents, 2))
    paused = np.zeros(agents, bool)
    t0 = time.perf_counter()
    for k in range(frames):
        for _ in range(stride):
            sim.iterate()
        t = sim.elapsed_time()
        want = ((t >= pause_at) & (t < pause_at + pause_len)).any(axis=1)
        for a in sim.agents():
            i = column[a.id]
            x, y = a.position
            pos[k, i] = (x, y)
            ori[k, i] = a.orientation
            if want[i] != paused[i]:
                a.model.desired_speed = 0.0 if want[i] else float(desired[i])
            if np.hypot(x - target[i, 0], y - target[i, 1]) < 0.8:
                target[i] = rng.uniform(low, high)
                a.target = tuple(target[i])
        paused = want
        if progress and (k + 1) % max(1, frames // 10) == 0:
            print(f"jupedsim: {100 * (k + 1) // frames:3d}%  {k + 1}/{frames}", file=sys.stderr)
    speed = np.zeros((frames, agents))
    speed[1:] = np.linalg.norm(np.diff(pos, axis=0), axis=-1) * fps
    speed[0] = speed[1] if frames > 1 else 0.0
    heading = np.arctan2(ori[..., 0], ori[..., 1])
    return dict(pos=pos, heading=heading, speed=speed, desired=desired,
                wall_s=time.perf_counter() - t0)


def simulate_living(seconds: float, fps: float, seed: int, *, inflow: float = 30.0,
                    width: float = 40.0, depth: float = 20.0, progress: bool = True):
    """A hall people walk through: agents enter by the west and south walls, leave by the east and north.

    A ``width`` x ``depth`` m JuPedSim hall (default 40 x 20): ``inflow`` agents per second (Poisson) arrive during the
    first ``seconds - 8`` s (slow walkers, walkers, runners) at a free spot of the west wall
    or the west half of the south wall (an arrival that finds no free spot in 8 tries is
    dropped), visit one or two random points inside (some pausing 1.5-4 s on the way), then
    walk out by the east wall or the east half of the north wall, where they are removed
    from the simulation.

    Returns:
      ``dict(pos=float64[F, M, 2], alive=bool[F, M], speed=float64[F, M], desired=float64[M],
      peak=int, wall_s=float, heading=float64[F, M])`` for the ``M`` agents ever seen (NaN
      positions and headings while absent; headings counter-clockwise from +x, JuPedSim's
      orientation vectors).
    """
    import jupedsim as jps
    import shapely

    dt_sim = 0.01
    stride = int(round(1.0 / (fps * dt_sim)))
    if abs(stride * fps * dt_sim - 1.0) > 1e-9:
        raise ValueError(f"--fps: {fps} must divide 100 (JuPedSim steps are 0.01 s), e.g. 25 or 50")
    rng = np.random.default_rng(seed)
    sim = jps.Simulation(model=jps.CollisionFreeSpeedModel(), geometry=shapely.box(0.0, 0.0, width, depth), dt=dt_sim)
    stage = sim.add_direct_steering_stage()
    journey = sim.add_journey(jps.JourneyDescription([stage]))
    frames = int(round(seconds * fps))
    t_arrive = np.cumsum(rng.exponential(1.0 / inflow, int(inflow * seconds * 2) + 10))
    t_arrive = t_arrive[t_arrive < max(seconds - 8.0, 1.0)]
    m = t_arrive.size
    kind = rng.choice(3, size=m, p=[0.2, 0.65, 0.15])
    desired = np.clip(np.where(kind == 0, rng.normal(0.8, 0.1, m),
                               np.where(kind == 1, rng.normal(1.35, 0.15, m), rng.uniform(2.8, 4.2, m))), 0.5, 4.5)
    visits = rng.integers(1, 3, m)
    pause_at = np.where(rng.random(m) < 0.5, t_arrive + rng.uniform(2.0, 10.0, m), np.inf)
    pause_len = rng.uniform(1.5, 4.0, m)
    pos = np.full((frames, m, 2), np.nan)
    ori = np.full((frames, m, 2), np.nan)
    alive = np.zeros((frames, m), bool)
    target = np.zeros((m, 2))
    left = visits.copy()
    column, paused, nxt = {}, np.zeros(m, bool), 0
    low, high = np.array([2.0, 2.0]), np.array([width - 2.0, depth - 2.0])
    t0 = time.perf_counter()
    for k in range(frames):
        for _ in range(stride):
            sim.iterate()
        t = sim.elapsed_time()
        while nxt < m and t_arrive[nxt] <= t:
            # A free spot on the west or south wall (up to 8 tries; else that arrival is dropped).
            for _ in range(8):
                p0 = ((0.4, float(rng.uniform(0.5, depth - 0.5))) if rng.random() < 0.6
                      else (float(rng.uniform(0.5, width / 2)), 0.4))
                if not list(sim.agents_in_range(p0, 0.5)):
                    break
            else:
                p0 = None
            if p0 is not None:
                aid = sim.add_agent(jps.CollisionFreeSpeedModelAgentParameters(
                    position=p0, journey_id=journey, stage_id=stage, desired_speed=float(desired[nxt]),
                    radius=0.2, time_gap=0.6 if desired[nxt] > 2.5 else 1.0))
                column[aid] = nxt
                target[nxt] = rng.uniform(low, high)
                sim.agent(aid).target = tuple(target[nxt])
            nxt += 1
        want = (t >= pause_at) & (t < pause_at + pause_len)
        for a in sim.agents():
            i = column[a.id]
            x, y = a.position
            pos[k, i] = (x, y)
            ori[k, i] = a.orientation
            alive[k, i] = True
            if want[i] != paused[i]:
                a.model.desired_speed = 0.0 if want[i] else float(desired[i])
            if np.hypot(x - target[i, 0], y - target[i, 1]) < 0.8:
                if left[i] > 0:
                    left[i] -= 1
                    target[i] = (rng.uniform(low, high) if left[i] > 0 else
                                 (width - 0.3, rng.uniform(0.5, depth - 0.5)) if rng.random() < 0.6
                                 else (rng.uniform(width / 2, width - 0.5), depth - 0.3))
                    a.target = tuple(target[i])
                else:
                    sim.mark_agent_for_removal(a.id)
        paused = want
        if progress and (k + 1) % max(1, frames // 10) == 0:
            print(f"jupedsim: {100 * (k + 1) // frames:3d}%  {k + 1}/{frames}, {sim.agent_count()} agents",
                  file=sys.stderr)
    seen = alive.any(axis=0)
    pos, ori, alive, desired = pos[:, seen], ori[:, seen], alive[:, seen], desired[seen]
    speed = np.zeros(alive.shape)
    both = alive[1:] & alive[:-1]
    speed[1:] = np.where(both, np.linalg.norm(np.nan_to_num(np.diff(pos, axis=0)), axis=-1) * fps, 0.0)
    return dict(pos=pos, alive=alive, speed=speed, desired=desired, peak=int(alive.sum(axis=1).max()),
                wall_s=time.perf_counter() - t0, heading=np.arctan2(ori[..., 1], ori[..., 0]))


def animate_living(sim: dict, fps: float, *, capacity: int | None = None, config=None, progress: bool = True):
    """Drives a living population from :func:`simulate_living`'s tracks: no column per agent ever seen.

    The crowd and the controller have ``capacity`` columns (default the peak of agents
    alive at once); an entering agent takes a free column (``spawn=``), a leaving one frees
    its column (``despawn=``), both in the controller's :meth:`update`, which passes them to
    the crowd in its commands. Nothing recompiles as agents come and go (counted: executables
    lowered or compiled after the first frame, from ``jax.monitoring``).

    Returns:
      per agent ever seen (``M``) and frame, as :func:`animate` (``clip``, ``motion_time``,
      ``weight``, ``requested`` ``[M, F, A]``, ``neutral``, ``rate``, ``state``, ``smoothed``,
      ``support``, ``heading`` ``[M, F]``) with ``column`` ``int[F, M]`` (-1 while absent),
      ``capacity``, ``recompiles``, ``ms_per_frame`` (crowd step) and ``controller_ms_per_frame``.
    """
    import jax

    import crowdsync as cs

    alive = sim["alive"]
    frames, m = alive.shape
    ground, _ = cs.tracks.from_simulator(np.nan_to_num(sim["pos"]))
    cap = int(capacity or sim["peak"])
    lib = cs.builtin_library()
    ctl = cs.LocomotionController(lib, cap, alive=False, **(config or {}))
    crowd = cs.Crowd(lib, cap, slots=ctl.slots)
    state, fr = crowd.init(alive=False), None
    dt = 1.0 / fps
    a = ctl.slots
    out = {k: np.zeros((m, frames, a), np.float32) for k in ("motion_time", "weight")}
    out["clip"] = np.full((m, frames, a), -1, np.int32)
    out["requested"] = np.full((m, frames, a), -1, np.int64)
    for k, dtype in (("neutral", np.float32), ("rate", np.float32), ("smoothed", np.float32),
                     ("heading", np.float32), ("state", np.int8), ("support", np.int8)):
        out[k] = np.zeros((m, frames), dtype)
    out["rate"][:] = 1.0
    column = np.full((frames, m), -1, np.int64)
    pool = cs.ColumnPool(cap, m)   # a free column per entering agent; a leaving one frees its own
    where = pool.column
    issued = np.full((cap, a), -1, np.int64)
    step_s = ctl_s = 0.0
    compiled = []   # executables lowered or compiled after the first frame (jax.monitoring)

    def count_compiles(event, duration, **kw):
        if event in ("/jax/core/compile/jaxpr_to_mlir_module_duration", "/jax/core/compile/backend_compile_duration"):
            compiled.append(kw.get("fun_name", "?"))
    for k in range(frames):
        new, gone = pool.update(alive[k], where=f"alive[{k}]")
        column[k, alive[k]] = where[alive[k]]
        pos = np.full((cap, 2), np.nan)
        live = alive[k]
        pos[where[live]] = ground[k, live]
        issued[gone] = -1
        issued[new] = -1
        t1 = time.perf_counter()
        cmds, rate = ctl.update(positions=pos, dt=dt, frame=fr, spawn=new, despawn=gone)
        t2 = time.perf_counter()
        state, fr = crowd.step(state, cmds, dt, rate)
        jax.block_until_ready(fr)
        t3 = time.perf_counter()
        if k == 0:
            jax.monitoring.register_event_duration_secs_listener(count_compiles)
        else:
            ctl_s += t2 - t1
            step_s += t3 - t2
        begun = np.asarray(cmds.start)
        issued[begun] = k
        clip, tau, w, neu, r, joined, dropped, sup = jax.device_get(
            (fr.clip, fr.motion_time, fr.weight, fr.neutral, fr.rate, fr.joined, fr.dropped, fr.support))
        ag, cols = np.flatnonzero(live), where[live]
        out["clip"][ag, k] = clip[cols]
        out["motion_time"][ag, k] = tau[cols]
        out["weight"][ag, k] = w[cols]
        out["neutral"][ag, k] = neu[cols]
        out["rate"][ag, k] = r[cols]
        out["support"][ag, k] = sup[cols]
        out["state"][ag, k] = ctl.state[cols]
        out["smoothed"][ag, k] = ctl.smoothed[cols]
        out["heading"][ag, k] = ctl.heading[cols]
        out["requested"][ag, k] = np.where(joined & (issued >= 0), issued, -1)[cols]
        issued[joined | dropped] = -1
        if progress and (k + 1) % max(1, frames // 10) == 0:
            print(f"animation: {100 * (k + 1) // frames:3d}%  {k + 1}/{frames}, {int(live.sum())} alive",
                  file=sys.stderr)
    jax.monitoring.unregister_event_duration_listener(count_compiles)
    out.update(column=column, capacity=cap, library=lib, controller=ctl,
               recompiles=len(compiled),
               ms_per_frame=1e3 * step_s / max(frames - 1, 1), controller_ms_per_frame=1e3 * ctl_s / max(frames - 1, 1),
               scale=np.full(m, float(ctl.scale[0])))
    return out


def animate(sim: dict, fps: float, *, progress: bool = True):
    """Drives the crowd engine with the locomotion controller from the simulated speeds.

    Returns:
      per frame and agent: ``clip``, ``motion_time``, ``weight`` ``[N, F, A]``, ``neutral``
      and ``rate`` ``[N, F]``, ``requested`` (frame of each joining start's request)
      ``[N, F, A]``, ``state`` ``[N, F]``, ``smoothed`` speeds ``[N, F]``, the start times
      of every agent, the controller and the timing.
    """
    import jax

    import crowdsync as cs

    speed = sim["speed"]
    frames, n = speed.shape
    lib = cs.builtin_library()
    ctl = cs.LocomotionController(lib, n)
    crowd = cs.Crowd(lib, n, slots=ctl.slots)
    dt = 1.0 / fps
    t0 = time.perf_counter()
    warm, fr = crowd.step(crowd.init(), None, dt)
    jax.block_until_ready(fr)
    compile_s = time.perf_counter() - t0
    state = crowd.init()
    a = ctl.slots
    out = {k: np.zeros((n, frames, a), np.float32) for k in ("motion_time", "weight")}
    out["clip"] = np.zeros((n, frames, a), np.int32)
    out["requested"] = np.full((n, frames, a), -1, np.int64)
    out["neutral"] = np.zeros((n, frames), np.float32)
    out["rate"] = np.zeros((n, frames), np.float32)
    out["state"] = np.zeros((n, frames), np.int8)
    out["smoothed"] = np.zeros((n, frames), np.float32)
    out["support"] = np.zeros((n, frames), np.int8)
    issued = np.full((n, a), -1, np.int64)
    starts = [[] for _ in range(n)]
    fr = None
    step_s = 0.0
    for k in range(frames):
        cmds, rate = ctl.update(speed[k], dt, fr)
        begun = np.asarray(cmds.start)
        issued[begun] = k
        for i in np.flatnonzero(begun.any(axis=1)):
            starts[i].append(k * dt)
        t1 = time.perf_counter()
        state, fr = crowd.step(state, cmds, dt, rate)
        jax.block_until_ready(fr)
        step_s += time.perf_counter() - t1
        clip, tau, w, neu, r, joined, dropped, sup = jax.device_get(
            (fr.clip, fr.motion_time, fr.weight, fr.neutral, fr.rate, fr.joined, fr.dropped, fr.support))
        out["clip"][:, k] = clip
        out["motion_time"][:, k] = tau
        out["weight"][:, k] = w
        out["neutral"][:, k] = neu
        out["rate"][:, k] = r
        out["support"][:, k] = sup
        out["state"][:, k] = ctl.state
        out["smoothed"][:, k] = ctl.smoothed
        out["requested"][:, k] = np.where(joined & (issued >= 0), issued, -1)
        issued[joined | dropped] = -1
        if progress and (k + 1) % max(1, frames // 10) == 0:
            print(f"animation: {100 * (k + 1) // frames:3d}%  {k + 1}/{frames}", file=sys.stderr)
    out.update(starts=starts, controller=ctl, library=lib, compile_s=compile_s,
               ms_per_frame=1e3 * step_s / frames)
    return out


def smooth_tracks(pos: np.ndarray, heading: np.ndarray, fps: float, time_constant: float):
    """The tracks filtered like the controller's speeds (exponential, ``time_constant`` s).

    A character that follows its agent through this filter moves as fast as the smoothed
    speed the controller matches (lagging it by about ``time_constant``), instead of
    stopping dead when a first-order pedestrian model does.

    Args:
      pos: ``float[F, N, 2]``; heading: ``float[F, N]`` radians.

    Returns:
      ``(float[F, N, 2], float[F, N])``.
    """
    if time_constant <= 0:
        return pos.copy(), heading.copy()
    alpha = 1.0 - math.exp(-1.0 / (fps * time_constant))
    head = np.unwrap(heading, axis=0)
    out_p = np.empty_like(pos)
    out_h = np.empty_like(head)
    out_p[0], out_h[0] = pos[0], head[0]
    for k in range(1, pos.shape[0]):
        out_p[k] = out_p[k - 1] + alpha * (pos[k] - out_p[k - 1])
        out_h[k] = out_h[k - 1] + alpha * (head[k] - out_h[k - 1])
    return out_p, out_h


def pose_on_tracks(anim: dict, tracks, agents: np.ndarray, fps: float, *, naive: bool):
    """World joint positions of ``agents`` on tracks (``float32[S, F, J, 3]``).

    The legs come from the blended clips in rotations (:func:`crowdsync.pose.pose_frames`;
    synchronized motion times, or each clip at its own clock at the same rates when
    ``naive``); the root follows ``tracks``, a pair
    ``(pos float[F, N, 2], heading float[F, N])`` (the simulator's, raw or smoothed).
    """
    import types

    import crowdsync as cs

    lib = anim["library"]
    rig = cs.pose.make_rig_library(lib)   # the rotation pose, the one the exported files use
    dt = 1.0 / fps
    ids = anim["clip"][agents]
    rate = anim["rate"][agents]
    f = ids.shape[1]
    if naive:
        taus = cs.naive_times(ids, dt, rate, anim["requested"][agents])
    else:
        taus = anim["motion_time"][agents]
    t_idle = np.mod(np.cumsum(rate * dt, axis=1), float(lib.clips[lib.neutral].total))
    by_frame = lambda x, dtype: np.ascontiguousarray(np.swapaxes(np.asarray(x), 0, 1), dtype)  # noqa: E731
    frames = types.SimpleNamespace(
        clip=by_frame(ids, np.int32), motion_time=by_frame(taus, np.float32),
        weight=by_frame(np.where(ids >= 0, anim["weight"][agents], 0.0), np.float32),
        neutral=by_frame(anim["neutral"][agents], np.float32), neutral_time=by_frame(t_idle, np.float32),
        rate=by_frame(rate, np.float32))
    scale = np.asarray(anim.get("scale", anim["controller"].scale)[agents], np.float32)
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(ids.shape[-1], len(agents)), frames, dt,
                                  scale=scale, root_xz=np.asarray(tracks[0][:f, agents], np.float32),
                                  heading=np.asarray(tracks[1][:f, agents], np.float32))
    return np.swapaxes(np.asarray(pose.positions), 0, 1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", type=int, default=300, help="pedestrians (default 300)")
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--fps", type=float, default=50.0, help="animation frame rate, dividing 100 (default 50)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--sample", type=int, default=24, help="agents posed and measured (default 24)")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("jupedsim-report"),
                   help="output folder (default ./jupedsim-report)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = p.parse_args(argv)
    if args.agents < 1 or args.seconds <= 0 or args.sample < 1:
        p.error("--agents, --seconds and --sample must be positive")
    try:
        import jupedsim  # noqa: F401
    except ImportError:
        print("jupedsim_crowd: error: jupedsim is not installed; pip install --no-deps 'jupedsim<2' "
              "&& pip install shapely deprecated", file=sys.stderr)
        return 1
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import crowdsync as cs
    import crowdsync.plot as csplot

    progress = not args.quiet
    fps = args.fps
    sim = simulate(args.agents, args.seconds, fps, args.seed, progress=progress)
    anim = animate(sim, fps, progress=progress)
    rng = np.random.default_rng(args.seed)
    who = np.sort(rng.choice(args.agents, size=min(args.sample, args.agents), replace=False))
    feet = cs.motion.builtin_motions()["walk"].feet
    raw = (sim["pos"], sim["heading"])
    smooth = smooth_tracks(sim["pos"], sim["heading"], fps, anim["controller"].smoothing)
    norm = anim["library"].clips[0].poses  # the skeleton the clips are posed on
    legs = cs.pose.make_leg_joints(norm.feet, norm.parents)
    skating, constraints = {}, {}
    for track_name, tracks in (("smoothed_tracks", smooth), ("raw_tracks", raw)):
        res, posed = {}, {}
        for version, naive in (("sync", False), ("naive", True)):
            pos = posed[version] = pose_on_tracks(anim, tracks, who, fps, naive=naive)
            res[version] = (pos, cs.pose.skating_ratio(pos, fps, feet, floor=0.0),
                            cs.pose.sliding_speed(pos, fps, feet, floor=0.0))
        skating[track_name] = res
        # The constraint stage on the same tracks: synchronized with the lock its support
        # drives, naive with the lock driven by contacts detected on its pose. The stage
        # anchors the root on the planted foot and restores the track while no foot is
        # planted; drift_max_m says how far a character left its agent's track.
        t1 = time.perf_counter()
        locks = cs.pose.compare_locks(posed["sync"], anim["support"][who], posed["naive"], legs, dt=1.0 / fps,
                                 scale=anim["controller"].scale[who], feet=feet)
        constraints[track_name] = cs.pose.lock_table(locks)
        constraints[track_name]["wall_s"] = time.perf_counter() - t1
        if track_name == "smoothed_tracks":
            con_s = locks["synchronized"]["lock"]["positions"]
            con_n = locks["naive"]["lock"]["positions"]
    pos_s, sk_s, sl_s = skating["smoothed_tracks"]["sync"]
    pos_n, sk_n, sl_n = skating["smoothed_tracks"]["naive"]
    frames = sim["speed"].shape[0]
    dt = 1.0 / fps
    gaps = [np.diff(s) for s in anim["starts"] if len(s) > 1]
    min_gap = float(min(g.min() for g in gaps)) if gaps else float(args.seconds)
    starts_per_s = float(sum(len(s) for s in anim["starts"]) / (args.agents * args.seconds))
    # Root speed of the animation (rate × synchronized blend speed) against the simulator's.
    ctl = anim["controller"]
    cid = np.clip(anim["clip"], 0, ctl.clip_speed.size - 1)
    w = np.where(anim["clip"] >= 0, anim["weight"], 0.0)
    anim_v = anim["rate"] * cs.blend_speed(w, ctl.clip_speed[cid], ctl.clip_cycle[cid]) * ctl.scale[:, None]
    sim_v = anim["smoothed"]
    moving = (sim_v > 0.65) & (sim_v < 6.0)
    match = float(np.mean(np.abs(anim_v[moving] - sim_v[moving]) / sim_v[moving] < 0.1)) if moving.any() else 1.0

    def finite(x):
        x = float(x)
        return x if math.isfinite(x) else 0.0

    metrics = {
        "agents": args.agents, "seconds": args.seconds, "fps": fps, "frames": frames, "seed": args.seed,
        "simulation_wall_s": sim["wall_s"], "crowd_compile_s": anim["compile_s"],
        "crowd_ms_per_frame": anim["ms_per_frame"],
        "skating": {
            "sample_agents": int(who.size), "metric_fps": sk_s.fps, "floor": "y = 0",
            **{track: {version: {"ratio_mean": finite(r[1].ratio.mean()),
                                 "sliding_cm_s": finite(np.nanmean(r[2].speed)) if np.isfinite(r[2].speed).any() else 0.0}
                       for version, r in res.items()}
               for track, res in skating.items()},
        },
        "constraints": constraints,
        "controller": {
            "starts_per_agent_second": starts_per_s, "min_seconds_between_starts": min_gap,
            "rate_min": finite(anim["rate"].min()), "rate_max": finite(anim["rate"].max()),
            "share_of_moving_frames_within_10pct": match,
            "state_share": {name: float(np.mean(anim["state"] == i)) for i, name in enumerate(ctl.state_names)},
        },
    }
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    # A representative agent: the median of the sample for the skating gain of the
    # constrained pair (not a best case).
    gain = (cs.pose.skating_ratio(con_n, fps, feet, floor=0.0).ratio
            - cs.pose.skating_ratio(con_s, fps, feet, floor=0.0).ratio)
    i = int(np.argsort(gain, kind="stable")[(gain.size - 1) // 2])
    fig = csplot.plot_feet({"synchronized": pos_s[i], "naive crossfade": pos_n[i],
                            "synchronized + support lock": con_s[i], "naive + contact lock": con_n[i]},
                           fps=fps, feet=feet, floor=0.0)
    fig.suptitle(f"agent {int(who[i])} on its (smoothed) JuPedSim track, the median of the "
                 f"{who.size} sampled agents for naive + contact lock minus synchronized + support lock "
                 "skating", fontsize="medium")
    fig.savefig(out / "feet.png", dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    order = np.argsort(sk_n.ratio)
    x = np.arange(who.size)
    ax.bar(x - 0.2, sk_n.ratio[order], 0.4, color="#de2d26", label="naive crossfade")
    ax.bar(x + 0.2, sk_s.ratio[order], 0.4, color="#3182bd", label="synchronized")
    ax.set_xlabel("sampled agent (sorted by naive skating)")
    ax.set_ylabel("GMD foot-skating ratio (20 fps)")
    ax.set_title("foot skating on JuPedSim tracks")
    ax.legend()
    fig.savefig(out / "skating.png", dpi=90)
    plt.close(fig)
    a = int(who[i])
    t = np.arange(frames) * dt
    fig, ax = plt.subplots(figsize=(10, 3.5), constrained_layout=True)
    ax.plot(t, sim["speed"][:, a], color="0.7", lw=0.8, label="simulator speed")
    ax.plot(t, anim["smoothed"][a], color="k", lw=1.2, label="smoothed")
    ax.plot(t, anim_v[a], color="tab:blue", lw=1.2, label="animation root speed (rate × blended clip speed)")
    # Gaits up to the walk are "walk", faster ones "run" (a blend counts by its faster gait).
    kind = np.array([0] + [1 if any(g in n.split("+")[-1] for g in ("walk", "shuffle")) else 2
                           for n in ctl.state_names[1:]])
    for s, col in ((1, "#a1d99b"), (2, "#fdae6b")):
        on = kind[anim["state"][a]] == s
        ax.fill_between(t, 0, 1, where=on, transform=ax.get_xaxis_transform(), color=col, alpha=0.3,
                        label=("walk" if s == 1 else "run"))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("m/s")
    ax.legend(fontsize="small", ncol=3)
    ax.set_title(f"agent {a}: speed, controller state and animation root speed")
    fig.savefig(out / "speeds.png", dpi=90)
    plt.close(fig)
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(9, 5.5), constrained_layout=True)
    names = ("stand", "walk", "run")
    cols = np.array(["0.6", "#31a354", "#e6550d"])
    # Twelve sampled agents, those that ran first, so every state shown appears.
    shown = sorted(who, key=lambda j: -int(kind[anim["state"][j]].max()))[:12]
    share = np.bincount(np.concatenate([kind[anim["state"][j]] for j in shown]), minlength=3)
    share = share / max(share.sum(), 1)
    for j in shown:
        st = kind[anim["state"][j]]
        ax.scatter(sim["pos"][:, j, 0], sim["pos"][:, j, 1], c=cols[st], s=2)
    ax.set_aspect("equal")
    ax.set_xlim(0, 24)
    ax.set_ylim(0, 16)
    ax.set_xlabel("x in the hall (m)")
    ax.set_ylabel("y in the hall (m)")
    ax.legend(handles=[Line2D([], [], color=cols[k], marker="o", ls="", ms=5,
                              label=f"{names[k]} ({100 * share[k]:.0f} % of these frames)")
                       for k in range(3)],
              title="controller state", loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    ax.set_title(f"JuPedSim tracks of {len(shown)} sampled agents, coloured by the state the "
                 "controller chose", fontsize="medium")
    fig.savefig(out / "tracks.png", dpi=90)
    plt.close(fig)
    sk = metrics["skating"]
    c = metrics["controller"]
    print(f"jupedsim_crowd: {args.agents} agents, {frames} frames at {fps:g} fps; simulation "
          f"{sim['wall_s']:.1f} s, crowd step {anim['ms_per_frame']:.2f} ms/frame (compile {anim['compile_s']:.1f} s)")
    for track, label in (("smoothed_tracks", "smoothed tracks"), ("raw_tracks", "raw tracks")):
        print(f"  foot skating on {who.size} agents' {label} (GMD, 20 fps): synchronized "
              f"{sk[track]['sync']['ratio_mean']:.4f} ({sk[track]['sync']['sliding_cm_s']:.1f} cm/s), naive "
              f"{sk[track]['naive']['ratio_mean']:.4f} ({sk[track]['naive']['sliding_cm_s']:.1f} cm/s)")
    for track, label in (("smoothed_tracks", "smoothed tracks"), ("raw_tracks", "raw tracks")):
        print(f"  support constraints on the {label} (GMD at y = 0 | at the lowest toe; planted-foot slide; "
              f"pops at release; farthest from the track):")
        for name, row in constraints[track].items():
            if not isinstance(row, dict):
                continue
            line = (f"    {name:<28} {row['ratio_y0']:.4f} | {row['ratio_window']:.4f}  "
                    f"slide {row['slide_cm_s']:.2f} cm/s")
            if "pops" in row:
                line += (f"  pops {row['pops']} of {row['releases']} releases  "
                         f"drift max {100 * row['drift_max_m']:.1f} cm")
            print(line)
    print(f"  controller: {c['starts_per_agent_second']:.3f} starts per agent-second, at least "
          f"{c['min_seconds_between_starts']:.2f} s apart; rate in [{c['rate_min']:.2f}, {c['rate_max']:.2f}]; "
          f"root speed within 10 % on {100 * c['share_of_moving_frames_within_10pct']:.1f} % of moving frames")
    print(f"  wrote {out}/: metrics.json feet.png skating.png speeds.png tracks.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
