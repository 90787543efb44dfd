"""JAX settings crowdsync applies when it is imported: XLA:CPU flags and a compile cache.

The flags are set by ``import crowdsync`` (library use and the command line alike), which
imports no JAX; the cache is turned on when crowdsync's engine first loads (the first use of
a name that needs JAX), before crowdsync compiles anything:

* **XLA:CPU flags.** jax/jaxlib 0.10.x route small reductions on XLA:CPU through YNNPACK
  fusions that measured about 20x slower for the crowd kernels (jax-ml/jax#37465). Unless
  ``XLA_FLAGS`` already chooses a value, crowdsync turns that fusion type off for
  reductions. On x86-64 it also caps XLA:CPU's instruction set at AVX
  (``--xla_cpu_max_isa=AVX``) unless ``XLA_FLAGS`` sets one: on a CPU with FMA, XLA lets
  LLVM fuse a product into the add that uses it, and which ones it fuses depends on how
  it splits each computation (so on the shapes); without FMA instructions every product
  and sum is rounded on its own, which the compiled CPU frame does too, so the two crowd
  engines agree to the bit for any slots, window and library. (XLA code in the same
  process then runs without FMA and AVX2; measured on the crowd step, see the
  performance guide.) ``CROWDSYNC_KEEP_XLA_FLAGS=1`` leaves the flags alone (the engines
  may then differ in the last bit).
* **Persistent compilation cache.** The crowd engine takes tens of seconds to compile;
  JAX can keep compiled kernels on disk so that the next process loads them instead.
  crowdsync points JAX's cache at ``$XDG_CACHE_HOME/crowdsync/jax`` (by default
  ``~/.cache/crowdsync/jax``) unless a cache folder is already chosen
  (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config.update("jax_compilation_cache_dir",
  ...)``, which are then kept). ``CROWDSYNC_NO_CACHE=1`` turns crowdsync's default off.
  Deleting the folder is always safe.

XLA reads its flags once, when JAX starts its backend (the first computation). If JAX has
already computed something when crowdsync is imported, the flags come too late: crowdsync
prints a one-line warning and the process runs without them (import crowdsync before the
first JAX computation, or set ``XLA_FLAGS`` yourself).
"""

from __future__ import annotations

import os
import pathlib
import platform
import sys
import warnings

_FLAG = "--xla_cpu_experimental_ynn_fusion_type=-reduce"
_ISA_FLAG = "--xla_cpu_max_isa=AVX"

NO_CACHE_ENV = "CROWDSYNC_NO_CACHE"
"""Set (to anything non-empty) to keep crowdsync from turning JAX's compile cache on."""

KEEP_FLAGS_ENV = "CROWDSYNC_KEEP_XLA_FLAGS"
"""Set to keep crowdsync from changing ``XLA_FLAGS``."""


def cache_folder() -> pathlib.Path:
    """crowdsync's default compile-cache folder: ``$XDG_CACHE_HOME/crowdsync/jax``."""
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "crowdsync" / "jax"


def _backend_started() -> bool:
    """Whether JAX has already started a backend (computed something) in this process."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - a JAX without this module
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else bool(getattr(xla_bridge, "_backends", None))


def _wanted(flags: str) -> list[str]:
    """crowdsync's XLA:CPU flags that ``flags`` does not already choose a value for."""
    out = [] if "xla_cpu_experimental_ynn_fusion_type" in flags else [_FLAG]
    if "xla_cpu_max_isa" not in flags and platform.machine().lower() in ("x86_64", "amd64"):
        out.append(_ISA_FLAG)
    return out


def apply_flags() -> bool:
    """Adds crowdsync's XLA:CPU flags to ``XLA_FLAGS``; returns whether it changed them.

    Warns (one line) when a flag is needed but JAX's backend already started.
    """
    if os.environ.get(KEEP_FLAGS_ENV):
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    wanted = _wanted(flags)
    if not wanted:
        return False
    os.environ["XLA_FLAGS"] = " ".join([flags, *wanted]).strip()
    if _backend_started():
        warnings.warn(
            "crowdsync was imported after JAX had already computed something, so its XLA:CPU "
            f"flags ({' '.join(wanted)}) do not apply: the crowd step may run slower and the "
            "compiled CPU frame may differ from the XLA engine in the last bit; import crowdsync "
            f"first, or set XLA_FLAGS yourself ({KEEP_FLAGS_ENV}=1 silences this)",
            RuntimeWarning, stacklevel=3)
    return True


def enable_compilation_cache() -> str | None:
    """Turns on JAX's persistent compilation cache in crowdsync's folder (module docstring).

    Returns:
      The folder JAX caches in (crowdsync's, or the one the user had chosen), or None when
      the cache is off (``CROWDSYNC_NO_CACHE`` set and no folder chosen, or the folder
      cannot be created).
    """
    import jax

    chosen = jax.config.jax_compilation_cache_dir
    if chosen:
        return str(chosen)
    if os.environ.get(NO_CACHE_ENV):
        return None
    folder = cache_folder()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    return str(folder)


def cached_kernels(folder: str | os.PathLike | None) -> int:
    """How many compiled kernels the cache folder holds (0 for None or a missing folder)."""
    if folder is None:
        return 0
    try:
        return sum(1 for p in pathlib.Path(folder).iterdir() if not p.name.startswith("."))
    except OSError:
        return 0


CACHE_DIR: str | None = None
"""The compile-cache folder in use once crowdsync's engine is loaded (None: off or not yet)."""


def apply() -> str | None:
    """Applies the flags and the compile cache; returns the cache folder (or None)."""
    global CACHE_DIR
    apply_flags()
    CACHE_DIR = enable_compilation_cache()
    return CACHE_DIR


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
