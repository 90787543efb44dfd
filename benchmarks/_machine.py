"""What machine a benchmark ran on (shared by the benchmark scripts)."""

import os
import platform

import jax


def machine() -> dict:
    """CPU model, core count, Python, JAX version and backend, and the XLA flags in force."""
    cpu = platform.processor() or platform.machine() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return dict(cpu=cpu, cores=os.cpu_count(), python=platform.python_version(), jax=jax.__version__,
                backend=jax.default_backend(), xla_flags=os.environ.get("XLA_FLAGS", ""))
