"""Hypothesis strategies shared by the core tests: random clips, libraries, schedules."""

import numpy as np
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync import Phase

GROUND = [int(Phase.DS), int(Phase.RS), int(Phase.LS), int(Phase.FL)]
CAPACITY = 6  # fixed library shapes: every example reuses one compiled step
MAX_LEN = 12


DURATIONS = (0.05, 0.1, 0.15, 0.2, 0.3, 0.45)


@st.composite
def clips(draw, name="c", max_len=MAX_LEN, durations=DURATIONS, jitter=0.01, tau0s=(0.0,)):
    """A valid random clip: cyclic or not, 1..max_len elements, every ground phase."""
    cyclic = draw(st.booleans())
    n = draw(st.integers(1, max_len))
    seq = [draw(st.sampled_from(GROUND))]
    for _ in range(n - 1):
        seq.append(draw(st.sampled_from([p for p in GROUND if p != seq[-1]])))
    if cyclic and n >= 2 and seq[-1] == seq[0]:
        seq[-1] = draw(st.sampled_from([p for p in GROUND if p not in (seq[-2], seq[0])]))
    durs = draw(st.lists(st.sampled_from(list(durations)), min_size=n, max_size=n))
    if jitter:
        durs = [d + draw(st.floats(0, jitter)) for d in durs]
    return cs.Clip(name, np.array(seq, np.int8), np.array(durs), cyclic, draw(st.sampled_from(list(tau0s))))


@st.composite
def libraries(draw):
    k = draw(st.integers(1, CAPACITY - 1))
    cl = [draw(clips(name=f"c{i}")) for i in range(k)]
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    return cs.ClipLibrary([idle] + cl, capacity=CAPACITY, max_length=MAX_LEN, neutral="idle")


@st.composite
def schedules(draw, lib, slots=4, horizon=4.0, max_commands=8):
    out = []
    for _ in range(draw(st.integers(1, max_commands))):
        t = round(draw(st.floats(0, horizon)), 4)
        kind = draw(st.sampled_from(["start"] * 6 + ["stop"] * 2 + ["reset"]))
        slot = draw(st.integers(0, slots - 1))
        if kind == "start":
            clip = draw(st.integers(1, len(lib) - 1)) if len(lib) > 1 else 0
            cyc = lib.clips[clip].cyclic
            out.append(cs.Start(t, slot, clip,
                                priority=draw(st.sampled_from([0.0, 1.0, 2.0, 3.0, 1.5])),
                                fade_in=draw(st.sampled_from([0.0, 0.1, 0.3])),
                                fade_out=draw(st.sampled_from([0.0, 0.1, 0.3])),
                                entry=draw(st.sampled_from(["first", "best", "same"])) if cyc else "first"))
        elif kind == "stop":
            out.append(cs.Stop(t, slot, fade_out=draw(st.sampled_from([None, 0.0, 0.2]))))
        else:
            out.append(cs.Reset(t))
    return sorted(out, key=lambda c: c.t)
