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
rig = cs.pose.make_rig_library(lib)          # the clips as rotations, the pose every export uses
_, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(tl.slots), tl, 1 / 60, scale=0.86)
positions = np.asarray(pose.positions)       # float32[F, J, 3], metres
print("foot-skating ratio:", float(cs.pose.skating_ratio(positions, 60, rig.feet, floor=0.0).ratio))
