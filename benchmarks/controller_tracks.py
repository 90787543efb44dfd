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

Run::

    python benchmarks/controller_tracks.py --agents 300 --seconds 20 --fps 50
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
    from crowdsync._controller import LocomotionController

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
    from crowdsync._controller import blend_speed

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
    args = p.parse_args(argv)
    try:
        import jupedsim  # noqa: F401
    except ImportError:
        print("controller_tracks: jupedsim is not installed: pip install --no-deps 'jupedsim<2' && "
              "pip install shapely deprecated wrapt", file=sys.stderr)
        return 1
    import crowdsync as cs

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _machine import machine

    sim = _example().simulate(args.agents, args.seconds, args.fps, args.seed, progress=False)
    ground, _ = cs.from_simulator(sim["pos"])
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
