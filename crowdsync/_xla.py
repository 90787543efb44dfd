"""XLA:CPU flags applied before JAX starts its backend.

jax/jaxlib 0.10.x route small reductions on XLA:CPU through YNNPACK fusions that measured
about 20x slower for the crowd kernels (jax-ml/jax#37465).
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


def machine() -> dict:
    """What this machine is: CPU model, core count, Python, JAX version and backend, XLA flags.

    The one description of the machine that the demo and the benchmark scripts print.
    """
    import platform

    import jax

    cpu = platform.processor() or platform.machine() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return dict(cpu=cpu, cores=os.cpu_count(), system=platform.system(), python=platform.python_version(),
                jax=jax.__version__, backend=jax.default_backend(), xla_flags=os.environ.get("XLA_FLAGS", ""))


def machine_line(m: dict | None = None) -> str:
    """:func:`machine` on one line."""
    m = machine() if m is None else m
    return (f"{m['cpu']}, {m['cores']} cores, {m['system']}, Python {m['python']}, "
            f"jax {m['jax']} ({m['backend']}), XLA_FLAGS={m['xla_flags']!r}")
