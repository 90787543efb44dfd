"""crowdsync in a dozen lines: a synchronized crowd, one character's timeline, its poses."""

import numpy as np

import crowdsync as cs

lib = cs.builtin_library()                   # walk, run, idle (neutral), jump, hop_left, hop_right, punch
crowd = cs.Crowd(lib, 1000)                  # 1000 characters, 4 action slots each
state = crowd.init()

start = np.zeros((1000, 4), bool)
start[:, 0] = True                           # everyone starts walking in slot 0...
state, frame = crowd.step(state, crowd.commands(start=start, clip="walk"), dt=1 / 60)
start = np.zeros((1000, 4), bool)
start[::2, 1] = True                         # ...and half of them break into a run (higher priority)
state, frame = crowd.step(state, crowd.commands(start=start, clip="run", priority=2.0, fade_in=0.5), dt=1 / 60)
for _ in range(120):                         # two seconds, one jitted call per frame
    state, frame = crowd.step(state, None, dt=1 / 60)
print("character 0: clips", frame.clip[0], "weights", frame.weight[0], "support",
      cs.Phase(int(frame.support[0])).name)

# One character's whole synchronized timeline, and its world joint positions.
tl = cs.synchronize(lib, [cs.Start(0.0, 0, "walk"), cs.Start(1.0, 1, "run", priority=2.0)], duration=3.0)
print(tl.to_text(max_steps=12))
norms, cyclic = [c.poses for c in lib.clips], [c.cyclic for c in lib.clips]
ids = np.concatenate([np.maximum(tl.clip, 0), np.full((len(tl.clip), 1), lib.neutral)], 1)
taus = np.concatenate([tl.motion_time, (tl.frame_time % lib["idle"].total)[:, None]], 1)
weights = np.concatenate([np.where(tl.clip >= 0, tl.weight, 0.0), tl.neutral[:, None]], 1)
positions = cs.pose.animate(norms, ids, taus, weights, 1 / 60, 0.86, cyclic=cyclic)   # float32[F, J, 3], metres
print("foot-skating ratio:", float(cs.pose.skating_ratio(positions, 60, norms[0].feet, floor=0.0).ratio))
