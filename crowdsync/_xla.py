"""XLA:CPU flags applied before JAX starts its backend.

jax/jaxlib 0.10.x route small reductions on XLA:CPU through YNNPACK fusions that measured
about 20x slower for the crowd kernels (research/performance.md §2.3, jax-ml/jax#37465).
Unless the user already chose a value, crowdsync turns that fusion type off for
reductions. It only takes effect if crowdsync is imported before JAX runs its first
computation; set ``XLA_FLAGS`` yourself otherwise. ``CROWDSYNC_KEEP_XLA_FLAGS=1`` leaves
the flags alone.
"""

import os

_FLAG = "--xla_cpu_experimental_ynn_fusion_type=-reduce"


def apply() -> None:
    if os.environ.get("CROWDSYNC_KEEP_XLA_FLAGS"):
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_experimental_ynn_fusion_type" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + _FLAG).strip()


apply()
