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
* **Compile time.** The XLA engine's crowd step is a large program (about 800 kernels at
  4 slots) and XLA:CPU's first compile of it took 34 s of CPU at 4 slots, most of it in
  LLVM (the MLIR fusion emitters, then LLVM's optimization passes and code generation).
  Unless ``XLA_FLAGS`` chooses them, crowdsync (on jaxlib 0.10 and later, where both
  exist) turns the fusion emitters off (``--xla_cpu_use_fusion_emitters=false``: XLA's
  elemental emitters instead) and LLVM's expensive passes off
  (``--xla_llvm_disable_expensive_passes=true``); neither changes a rounding (the two
  engines stay bit for bit alike), and together they took the compile to under half
  (the performance guide has the figures) for a crowd step that runs as fast at 10 000
  characters. (XLA code in the same process then compiles with them too.)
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
_COMPILE_FLAGS = ("--xla_cpu_use_fusion_emitters=false", "--xla_llvm_disable_expensive_passes=true")
"""The compile-time flags (module docstring), each added unless ``XLA_FLAGS`` names it."""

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


def _jaxlib_at_least(major: int, minor: int) -> bool:
    """Whether the installed jaxlib is at least ``major.minor`` (read without importing it)."""
    from importlib import metadata

    try:
        parts = metadata.version("jaxlib").split(".")[:2]
        return tuple(int("".join(ch for ch in p if ch.isdigit()) or 0) for p in parts) >= (major, minor)
    except (metadata.PackageNotFoundError, ValueError):  # unknown: a flag it lacks would abort
        return False


def _wanted(flags: str) -> list[str]:
    """crowdsync's XLA:CPU flags that ``flags`` does not already choose a value for."""
    out = [] if "xla_cpu_experimental_ynn_fusion_type" in flags else [_FLAG]
    if "xla_cpu_max_isa" not in flags and platform.machine().lower() in ("x86_64", "amd64"):
        out.append(_ISA_FLAG)
    compile_flags = [f for f in _COMPILE_FLAGS if f[2:].split("=")[0] not in flags]
    if compile_flags and _jaxlib_at_least(0, 10):
        out.extend(compile_flags)
    return out


def apply_flags() -> bool:
    """Adds crowdsync's XLA:CPU flags to ``XLA_FLAGS``; returns whether it changed them.

    Warns (one line) when a flag is needed but JAX's backend already started (not for the
    compile-time flags alone: without them the first compile only takes longer).
    """
    if os.environ.get(KEEP_FLAGS_ENV):
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    wanted = _wanted(flags)
    if not wanted:
        return False
    os.environ["XLA_FLAGS"] = " ".join([flags, *wanted]).strip()
    late = [f for f in wanted if f not in _COMPILE_FLAGS]  # the compile-time ones only cost time
    if late and _backend_started():
        warnings.warn(
            "crowdsync was imported after JAX had already computed something, so its XLA:CPU "
            f"flags ({' '.join(late)}) do not apply: the crowd step may run slower and the "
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
