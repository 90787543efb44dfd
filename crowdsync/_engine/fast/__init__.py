"""The compiled CPU fast path of the crowd frame: one XLA FFI custom call per frame.

The whole frame of a crowd (population, commands, the step boundaries, the quiet step and
the outputs) runs as one C++ loop over the characters (``engine.cc``), called from inside
``jax.jit`` with :func:`jax.ffi.ffi_call` on the state's donated buffers, in place: no
compaction of the buffers, and the busy characters cost what their work costs. The quiet
characters (no command, no step boundary this frame: most of a frame's) go eight at a time
through SIMD lanes (``quiet_lanes``: their fields gathered into vector registers, the
quiet step computed there with selects for its branches, the results scattered back), the
others one by one through the full step; ``CROWDSYNC_FAST_LANES=0`` (read at every frame)
takes the quiet ones one by one through the scalar quiet step instead, the lanes'
reference (``tests/test_fast_lanes.py`` holds them to the bit). The
arithmetic is the XLA engine's, operation for operation in float32, with the reciprocals
XLA:CPU makes written out and no fused multiply-adds on either side (crowdsync caps XLA:CPU
at AVX, ``--xla_cpu_max_isa=AVX``, because which products XLA fuses into an FMA depends on
how it splits each computation), so the two paths give the same bits on random traffic
for any slots, window and library (``tests/test_fast_engine.py``, ``tests/test_fast_params.py``).
An ``XLA_FLAGS`` that sets its own ``--xla_cpu_max_isa`` (or ``CROWDSYNC_KEEP_XLA_FLAGS=1``)
can move the XLA engine's last bits away from the fast path's.

The same library holds the pose stage (``pose.cc``, :func:`pose`: sampling, the rotation
blend, the root and FK fused per character, one custom call ``crowdsync_pose``), which
:func:`crowdsync.pose.pose_frame` runs on the CPU; it agrees with the JAX stages to float32
rounding, not bit for bit (``tests/test_pose_kernel.py`` states the tolerances), and the
support-constraint stage (``constraints.cc``, :func:`constraints`: the locks, the anchored
root, the hips and the leg IK per character, one custom call ``crowdsync_constraints``),
which :func:`crowdsync.pose.apply_support_constraints` and the offline
:func:`crowdsync.pose.constrain_crowd` / ``constrain_clip`` run on the CPU, also to float32
rounding (``tests/test_constraints_kernel.py``). :func:`posed` runs the two in one custom call
``crowdsync_posed`` (each block of characters posed, then constrained, the same code), which
:class:`crowdsync.pose.PosedCrowd` takes (``tests/test_posed.py``).

**Toolchain.** C++17 against the XLA FFI headers that jaxlib ships
(:func:`jax.ffi.include_dir`), compiled with the system's C++ compiler (``$CXX``, else
``c++`` / ``g++`` / ``clang++``). Where a compiler is present at install time, ``setup.py``
builds the library into this package (:func:`packaged_path`, named by the sources, the
codes, the CPU's flags and the jax / jaxlib versions), so a first ``Crowd`` builds nothing
and the machine needs no compiler afterwards. Otherwise (no compiler at install, another
jaxlib or CPU since, or the sources of ``$CROWDSYNC_FAST_SOURCES``) the first process that
needs it builds it into ``$XDG_CACHE_HOME/crowdsync/fast`` (by default
``~/.cache/crowdsync/fast``; a few seconds, once per source version and jaxlib), then
loads it with :mod:`ctypes`. ``pip install`` never needs a compiler; where there is none
at run time either (or the build or the load fails) :func:`available` is False, one
:class:`FastPathWarning` per process says why
(:func:`reason` has the whole message), and the crowd runs the XLA engine; under
``CROWDSYNC_REQUIRE_FAST=1`` (a CI that must test the compiled path) it raises
:class:`BuildError` instead. ``CROWDSYNC_FAST=0`` turns the fast path off quietly.

**One source for the codes.** The C++ does not write the codes and limits it shares with
Python (slot statuses, phases, entry rules, footstep and anomaly bits, ``MAX_A``,
``MAX_K``, ``MAX_CROSSINGS``, ``AGE_MAX``): the build generates them into a ``codes.h``
(:func:`codes_header`, from :mod:`crowdsync._engine.codes`), and the loader compares the
values the library was compiled with (``cs_constants()``) with :func:`constants`,
refusing a library that differs and naming the constant; it checks the buffer layout
(``cs_layout()``) against the state's storage the same way. Numba was the other candidate: it would add a dependency and its
compile of a kernel this size takes minutes on this machine against seconds for g++.

The fast path covers what a game loop runs: float32 state, one device, no recording
(``init(record=True)`` states and sharded crowds run the XLA engine). ``synchronize``'s
one-character timelines record on it through ctypes (:func:`run_recorded`: the C++ keeps
the recording fields and writes each frame's step records, nothing is compiled).
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import os
import pathlib
import platform
import shutil
import subprocess
import tempfile
import threading
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .. import state as S
from ..algebra import Phase
from ..codes import Anomaly, Entry, Footstep, SlotStatus

_HERE = pathlib.Path(__file__).resolve().parent
SOURCES = ("engine.h", "engine.cc", "ffi.cc", "pose.h", "pose.cc", "constraints.h", "constraints.cc")
UNITS = ("engine", "ffi", "pose", "constraints")  # the sources compiled, each to its object
UNIT_FLAGS = {"pose": ("-O3", "-fno-trapping-math"), "constraints": ("-O3", "-fno-trapping-math")}
"""Flags one unit adds to :func:`flags`: the pose stage's joint loops are vectorized (-O3;
no trapping math lets the normalization's guarded divisions be computed in every lane and
selected), and the constraint stage is built the same way. Neither changes a rounding:
-ffp-contract=off still holds, nothing is reassociated."""
SOURCES_ENV = "CROWDSYNC_FAST_SOURCES"
"""A folder holding other :data:`SOURCES` to build instead of the package's (for developing the engine, and for ``tests/mutants.py``, which builds altered
copies to check that the tests notice)."""
REQUIRE_ENV = "CROWDSYNC_REQUIRE_FAST"
"""``CROWDSYNC_REQUIRE_FAST=1``: a fast path that cannot be built or loaded raises
:class:`BuildError` wherever its availability is asked (``Crowd``, :func:`available`)
instead of falling back to the XLA engine, so a test suite fails rather than skips
(``CROWDSYNC_FAST=0``, the deliberate opt-out, still turns it off)."""
TARGET = "crowdsync_frame"
POSE_TARGET = "crowdsync_pose"
CONSTRAINTS_TARGET = "crowdsync_constraints"
POSED_TARGET = "crowdsync_posed"
FLAGS = ("-std=c++17", "-O2", "-ffp-contract=off", "-fno-math-errno", "-fno-strict-aliasing", "-fPIC",
         "-shared")
"""Compiler flags: IEEE float32 in the sources' order (no FMA contraction, no fast-math:
every product and sum rounded on its own, as XLA:CPU does under crowdsync's flags, which
cap it at AVX: no FMA instructions); the state's byte block is read as bools and int8 codes
(no strict aliasing). The last one links. :func:`flags` adds the CPU's own."""


def _cpu_features() -> set[str]:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def flags() -> tuple[str, ...]:
    """:data:`FLAGS` with ``-mavx2`` where this x86-64 CPU has it (wider integer and
    float vectors for the loops the compiler vectorizes; no ``-mfma``: the build must not
    fuse). The build is per machine (the flags are part of its cache key)."""
    if platform.machine().lower() in ("x86_64", "amd64") and "avx2" in _cpu_features():
        return FLAGS[:2] + ("-mavx2",) + FLAGS[2:]
    return FLAGS

MAX_SLOTS, MAX_ROWS = 16, 16  # the C++ MAX_A and MAX_K (its scratch arrays' sizes, generated into codes.h)
POSE_MAX_SLOTS, POSE_MAX_JOINTS = MAX_SLOTS, 256  # the pose stage's: MAX_A and POSE_MAX_J (generated too)

# The enums generated into codes.h: (C++ enum name, its element type, the Python enum, the
# prefix of the C++ member names).
_ENUMS = (("SlotStatus", "int8_t", SlotStatus, ""), ("PhaseCode", "int8_t", Phase, ""),
          ("Entry", "int8_t", Entry, "ENTRY_"), ("Footstep", "int8_t", Footstep, ""),
          ("Anomaly", "uint8_t", Anomaly, "ANOMALY_"))


def constants() -> dict[str, int]:
    """Every code and limit the C++ shares with Python, by name (``"MAX_A"``,
    ``"SlotStatus.FREE"``, ...): what :func:`codes_header` writes and the loader checks."""
    out = {"MAX_A": MAX_SLOTS, "MAX_K": MAX_ROWS, "MAX_CROSSINGS": S.MAX_CROSSINGS, "AGE_MAX": S.AGE_MAX,
           "POSE_MAX_J": POSE_MAX_JOINTS}
    for name, _, enum_, _ in _ENUMS:
        out.update({f"{name}.{m.name}": int(m) for m in enum_})
    return out


def codes_header() -> str:
    """The text of the generated ``codes.h``: the limits and the enums from the Python codes,
    and ``CS_CONSTANTS(X)``, their list (``X("SlotStatus.FREE", FREE)``) for ``cs_constants()``."""
    lines = ["// Generated by crowdsync/_engine/fast/__init__.py (codes_header) from the Python codes",
             "// at build time: do not edit, change crowdsync/_engine/codes.py (or algebra.Phase,",
             "// state.MAX_CROSSINGS / AGE_MAX, fast.MAX_SLOTS / MAX_ROWS / POSE_MAX_JOINTS) instead.",
             "#pragma once", "", "#include <cstdint>", "", "namespace cs {", ""]
    c = constants()
    limits = {"MAX_A": "action slots at most (scratch arrays are sized by MAX_A and MAX_K)",
              "MAX_K": "window rows at most (window + 1)",
              "MAX_CROSSINGS": "step boundaries crossed in one frame at most",
              "AGE_MAX": "a pending start's age saturates here",
              "POSE_MAX_J": "joints of the pose stage at most (its scratch arrays' size)"}
    symbols = []
    for name, why in limits.items():
        lines.append(f"constexpr int32_t {name} = {c[name]};  // {why}")
        symbols.append((name, name))
    for name, ctype, enum_, prefix in _ENUMS:
        lines += ["", f"// {enum_.__qualname__}: {(enum_.__doc__ or '').strip().splitlines()[0]}",
                  f"enum {name} : {ctype} {{"]
        for m in enum_:
            message = getattr(m, "message", "")
            lines.append(f"  {prefix}{m.name} = {int(m)},{'  // ' + message if message else ''}")
            symbols.append((f"{name}.{m.name}", f"{prefix}{m.name}"))
        lines.append("};")
    lines += ["", "#define CS_CONSTANTS(X) \\"]
    lines += [f"  X(\"{n}\", cs::{sym}) \\" for n, sym in symbols]
    lines += ["", "}  // namespace cs", ""]
    return "\n".join(lines)


def check_constants(text: str) -> None:
    """Compares a library's ``cs_constants()`` text (``"NAME=value;..."``) with :func:`constants`.

    Raises:
      BuildError: a constant differs, is missing or is unknown (the message names it).
    """
    got = {}
    for item in filter(None, text.split(";")):
        name, _, value = item.partition("=")
        got[name] = int(value)
    want = constants()
    for name, value in want.items():
        if name not in got:
            raise BuildError(f"cs_constants: the compiled frame has no {name} (Python: {value})")
        if got[name] != value:
            raise BuildError(f"cs_constants: the compiled frame has {name} = {got[name]}, the Python codes "
                             f"{value} (the library was not built from the generated codes.h)")
    extra = sorted(set(got) - set(want))
    if extra:
        raise BuildError(f"cs_constants: the compiled frame has {extra[0]} = {got[extra[0]]}, unknown to Python")
_CTYPES = {"int8_t": np.int8, "uint8_t": np.uint8, "int16_t": np.int16, "int32_t": np.int32,
           "float": np.float32, "bool": np.bool_}
_GROUPS = ("state", "commands", "library", "params", "frame", "storage")


class BuildError(RuntimeError):
    """The fast path could not be compiled or loaded (the message says why)."""


@dataclasses.dataclass(frozen=True)
class Field:
    name: str
    dtype: np.dtype
    shape: str  # per-character shape code of engine.h ("", "A", "AK", "2", "A2"; library: "C", "CL", "CL1")


def cache_folder() -> pathlib.Path:
    """Where the compiled library is kept: ``$XDG_CACHE_HOME/crowdsync/fast``."""
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "crowdsync" / "fast"


def _compiler() -> str | None:
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def source_folder() -> pathlib.Path:
    """Where the C++ sources are read from: ``$CROWDSYNC_FAST_SOURCES``, else this package."""
    other = os.environ.get(SOURCES_ENV)
    return pathlib.Path(other).resolve() if other else _HERE


def _key(cxx: str, src: pathlib.Path, sources=SOURCES) -> str:
    h = hashlib.sha256()
    for name in sources:
        h.update((src / name).read_bytes())
    h.update(codes_header().encode())
    h.update(" ".join(flags()).encode())
    h.update(repr(sorted(UNIT_FLAGS.items())).encode())
    h.update(cxx.encode())
    h.update(jax.__version__.encode())
    import jaxlib
    h.update(jaxlib.__version__.encode())
    return h.hexdigest()[:16]


PACKAGED = "prebuilt"
"""The compiler name in the cache key of the library built at install time (``setup.py``):
the packaged library does not depend on which compiler built it, only on the sources, the
codes, the flags (the CPU's) and the jax / jaxlib versions."""


def packaged_path() -> pathlib.Path:
    """Where the library built at install time sits: in this package, named by its key (a
    different jaxlib, CPU or source version names another file, so it is never loaded)."""
    return _HERE / f"crowdsync_fast_{_key(PACKAGED, _HERE)}.so"


def build(force: bool = False, *, out: pathlib.Path | str | None = None) -> pathlib.Path:
    """Compiles the fast path (once per source version) and returns the library's path.

    The sources are read from :func:`source_folder`; ``codes.h`` is generated into the
    build's work folder from the Python codes (:func:`codes_header`), so the C++ never
    retypes a code or a limit. With the package's own sources, a library built at install
    time (:func:`packaged_path`, by ``setup.py`` where a compiler was present) is used as it
    is: no compiler is needed at run time. Else the library is built into
    :func:`cache_folder` on first use.

    Args:
      force: build even if the library exists.
      out: build into this file instead (the install-time build; nothing is cached).

    Raises:
      BuildError: no C++ compiler, a source missing, or the compiler failed (its output
        is in the message).
    """
    src = source_folder()
    if out is None and not force and src == _HERE and packaged_path().exists():
        return packaged_path()
    cxx = _compiler()
    if cxx is None:
        raise BuildError("no C++ compiler found (set CXX, or install g++ or clang++)")
    missing = [name for name in SOURCES if not (src / name).is_file()]
    if missing:
        raise BuildError(f"{SOURCES_ENV if src != _HERE else 'the package'}: {src} has no {', '.join(missing)}")
    if (src / "codes.h").exists():
        raise BuildError(f"{src / 'codes.h'}: a codes.h beside the sources would shadow the generated one "
                         "(the codes are generated from crowdsync/_engine/codes.py at build time)")
    if out is not None:
        with tempfile.TemporaryDirectory() as tmp:
            _compile(cxx, src, pathlib.Path(tmp), pathlib.Path(out), None)
        return pathlib.Path(out)
    folder = cache_folder()
    path = folder / f"crowdsync_fast_{_key(cxx, src)}.so"
    if path.exists() and not force:
        return path
    folder.mkdir(parents=True, exist_ok=True)
    # ffi.cc (with XLA's headers, the slow one) does not read engine.cc, pose.cc or
    # constraints.cc: its object is kept and reused while ffi.cc, the headers and the codes
    # are the same (an edit of one of those then recompiles that file alone).
    ffi_obj = folder / f"crowdsync_ffi_{_key(cxx, src, ('engine.h', 'pose.h', 'constraints.h', 'ffi.cc'))}.o"
    _compile(cxx, src, folder, path, ffi_obj)
    return path


def _compile(cxx: str, src: pathlib.Path, folder: pathlib.Path, path: pathlib.Path,
             ffi_obj: pathlib.Path | None) -> None:
    """Compiles ``src``'s :data:`UNITS` (in parallel) and links them into ``path``, in a work
    folder inside ``folder``; ``ffi_obj``: where ffi.cc's object is kept and reused (None:
    not kept)."""
    with tempfile.TemporaryDirectory(dir=folder) as work:
        pathlib.Path(work, "codes.h").write_text(codes_header())
        objs = [str(ffi_obj) if name == "ffi" and ffi_obj is not None and ffi_obj.exists()
                else os.path.join(work, f"{name}.o") for name in UNITS]
        fl = flags()
        jobs = [subprocess.Popen([cxx, *fl[:-1], *UNIT_FLAGS.get(name, ()), "-c", "-I", work, "-I", str(src), "-I", jax.ffi.include_dir(),
                                  str(src / f"{name}.cc"), "-o", obj],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                for name, obj in zip(UNITS, objs) if obj.startswith(work)]
        results = [(job.args, *job.communicate(), job.returncode) for job in jobs]
        new_ffi = objs[UNITS.index("ffi")]
        if ffi_obj is not None and new_ffi.startswith(work) and all(r[-1] == 0 for r in results):
            shutil.copy(new_ffi, new_ffi + ".keep")
            os.replace(new_ffi + ".keep", ffi_obj)
        tmp = os.path.join(work, "crowdsync_fast.so")
        link = subprocess.run([cxx, *fl, *objs, "-o", tmp], capture_output=True, text=True)
        results.append((link.args, link.stdout, link.stderr, link.returncode))
        for args, _, err, code in results:
            if code != 0:
                first = next((line.strip() for line in err.splitlines() if "error" in line), f"exit code {code}")
                raise BuildError(f"the C++ build failed: {first}\n{' '.join(args)} failed ({code}):\n{err[-4000:]}")
        path.parent.mkdir(parents=True, exist_ok=True)
        part = f"{path}.{os.getpid()}.tmp"
        shutil.copy(tmp, part)
        os.replace(part, path)  # atomic: a concurrent process sees the old file or the new one


class _Loaded:
    def __init__(self, path: pathlib.Path):
        self.path = path
        self.dll = ctypes.CDLL(str(path))
        self.dll.cs_layout.restype = ctypes.c_char_p
        self.dll.cs_frame_ptrs.restype = ctypes.c_int
        self.dll.cs_frame_ptrs.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        if not hasattr(self.dll, "cs_constants"):
            raise BuildError(f"{path}: no cs_constants() (a library from an older source)")
        self.dll.cs_constants.restype = ctypes.c_char_p
        check_constants(self.dll.cs_constants().decode())
        self.layout = _parse(self.dll.cs_layout().decode())
        if not hasattr(self.dll, "cs_pose_layout"):
            raise BuildError(f"{path}: no cs_pose_layout() (a library from an older source)")
        self.dll.cs_pose_layout.restype = ctypes.c_char_p
        self.pose_layout = _parse_pose(self.dll.cs_pose_layout().decode())
        if not hasattr(self.dll, "cs_constraints_layout"):
            raise BuildError(f"{path}: no cs_constraints_layout() (a library from an older source)")
        self.dll.cs_constraints_layout.restype = ctypes.c_char_p
        self.constraints_layout = _parse_constraints(self.dll.cs_constraints_layout().decode())
        self.record_layout = None
        if hasattr(self.dll, "cs_record_layout"):  # recording (synchronize): a library from these sources has it
            self.dll.cs_record_layout.restype = ctypes.c_char_p
            self.record_layout = _parse_record(self.dll.cs_record_layout().decode())
            self.dll.cs_frame_record_ptrs.restype = self.dll.cs_current_record.restype = ctypes.c_int
            self.dll.cs_frame_record_ptrs.argtypes = [ctypes.c_void_p] * 5
            self.dll.cs_current_record.argtypes = [ctypes.c_void_p] * 4
        jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(self.dll.cs_frame), platform="cpu")
        jax.ffi.register_ffi_target(POSE_TARGET, jax.ffi.pycapsule(self.dll.cs_pose), platform="cpu")
        jax.ffi.register_ffi_target(CONSTRAINTS_TARGET, jax.ffi.pycapsule(self.dll.cs_constraints), platform="cpu")
        if not hasattr(self.dll, "cs_posed"):
            raise BuildError(f"{path}: no cs_posed (a library from an older source)")
        jax.ffi.register_ffi_target(POSED_TARGET, jax.ffi.pycapsule(self.dll.cs_posed), platform="cpu")


def _parse(text: str) -> dict[str, tuple[Field, ...]]:
    groups = {}
    for part in text.split(";"):
        group, fields = part.split("=")
        if group == "storage":  # name:type:shape:block, checked against _state.STORAGE
            stored = tuple(tuple(f.split(":")[i] for i in (0, 3, 2)) for f in fields.split(",") if f)
            if stored != S.STORAGE:
                raise BuildError(f"cs_layout: the compiled frame stores {stored}, crowdsync/_engine/state.py "
                                 f"{S.STORAGE} (engine.h and _state.STORAGE must list the same fields)")
            groups[group] = ()
            continue
        groups[group] = tuple(Field(n, np.dtype(_CTYPES[t]), s)
                              for n, t, s in (f.split(":") for f in fields.split(",") if f))
    if tuple(groups) != _GROUPS:
        raise BuildError(f"cs_layout: groups {tuple(groups)}, expected {_GROUPS}")
    if tuple(f.name for f in groups["state"]) != S.BLOCKS + ("alive",):
        raise BuildError(f"cs_layout: state blocks {[f.name for f in groups['state']]}, expected {S.BLOCKS}")
    return groups


def _parse_record(text: str) -> dict[str, tuple[Field, ...]]:
    """``cs_record_layout()``: the recording fields and the record's, checked against
    CharState's recording fields and StepRecord (same names, same order)."""
    groups = {}
    for part in text.split(";"):
        group, fields = part.split("=")
        groups[group] = tuple(Field(n, np.dtype(_CTYPES[t]), s)
                              for n, t, s in (f.split(":") for f in fields.split(",") if f))
    want = {"record_state": tuple(f.name for f in dataclasses.fields(S.CharState))[-11:-1],
            "records": S.StepRecord._fields}
    for group, names in want.items():
        got = tuple(f.name for f in groups.get(group, ()))
        if got != names:
            raise BuildError(f"cs_record_layout: {group} {got}, expected {names} (engine.h and "
                             f"crowdsync/_engine/state.py must list the same fields)")
    return groups


class FastPathWarning(RuntimeWarning):
    """The compiled CPU frame is not used (no compiler, a failed build or load): crowds run
    the XLA engine. Issued once per process; ``CROWDSYNC_REQUIRE_FAST=1`` raises instead."""


_lock = threading.Lock()
_loaded: _Loaded | None = None
_failure: str | None = None
_warned = False


def _load() -> _Loaded:
    global _loaded, _failure
    with _lock:
        if _loaded is None and _failure is None:
            try:
                if not all(hasattr(getattr(jax, "ffi", None), f) for f in ("ffi_call", "include_dir", "pycapsule")):
                    raise BuildError(f"jax {jax.__version__} has no jax.ffi custom calls (a newer jax has)")
                _loaded = _Loaded(build())
            except (BuildError, OSError) as e:
                _failure = str(e)
        if _loaded is None:
            raise BuildError(_failure)
        return _loaded


def _off() -> bool:
    return os.environ.get("CROWDSYNC_FAST", "") == "0"


def required() -> bool:
    """Whether ``CROWDSYNC_REQUIRE_FAST=1`` is set: an unavailable fast path then raises."""
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def available() -> bool:
    """Whether the fast path is compiled and loaded (it builds it on the first call).

    False while ``CROWDSYNC_FAST=0`` is set (read at every call: crowds then run the XLA
    engine; a deliberate choice, so nothing is said). Where it cannot be built or loaded,
    False with one :class:`FastPathWarning` per process saying why, or, under
    ``CROWDSYNC_REQUIRE_FAST=1``, a :class:`BuildError`.

    Raises:
      BuildError: the fast path is not available and ``CROWDSYNC_REQUIRE_FAST=1`` is set.
    """
    global _warned
    if _off():
        return False
    try:
        _load()
        return True
    except BuildError as e:
        if required():
            raise BuildError(f"{REQUIRE_ENV}=1, but the compiled CPU frame is not available: {e}") from None
        if not _warned:
            _warned = True
            first = str(e).splitlines()[0] if str(e) else "unknown"
            warnings.warn(f"crowdsync: the compiled CPU frame is not available, crowds run the XLA engine "
                          f"(slower, and its first step compiles for tens of seconds): {first} "
                          f"(fast_path_reason() has the whole message; CROWDSYNC_FAST=0 chooses XLA quietly)",
                          FastPathWarning, stacklevel=2)
        return False


BACKENDS = ("auto", "xla", "cpu")
"""The compiled stages' backends (the pose stage's, the constraint stage's)."""


def use_compiled(backend: str, stage: str, why: str | None, doing: str) -> bool:
    """Whether a stage runs on the compiled CPU path: never for ``backend="xla"``; for
    ``"cpu"`` always, or an error (:class:`BuildError` when the library is not available,
    ``ValueError`` naming ``why`` when this input cannot run there: "cannot {doing}"); for
    ``"auto"`` where it can (JAX on the CPU, the library available, ``why`` None).

    Args:
      backend: one of :data:`BACKENDS`.
      stage: the stage's name in the messages ("pose stage").
      why: why this input cannot run on the compiled stage, or None.
      doing: what the stage does to it, for the message ("pose this frame").
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: {backend!r} is not one of {BACKENDS}")
    if backend == "xla":
        return False
    if backend == "cpu":
        if not available():
            raise BuildError(f"backend: 'cpu' asked for, but the compiled CPU {stage} is not available: {reason()}")
        if why is not None:
            raise ValueError(f"backend: 'cpu' cannot {doing}: {why}")
        return True
    return why is None and jax.default_backend() == "cpu" and available()


def reason() -> str | None:
    """Why the fast path is not available (None when it is)."""
    if _off():
        return "turned off (CROWDSYNC_FAST=0)"
    return None if available() else _failure


def layout() -> dict[str, tuple[Field, ...]]:
    """The buffer order of the compiled frame, by group (read from the library)."""
    return _load().layout


def supports(state) -> str | None:
    """Why ``state`` cannot run on the fast path (None when it can)."""
    if not isinstance(state, S.CrowdState):
        if isinstance(state, S.CharState) and state.w_start is not None:
            return "a recording state (record=True) runs the XLA engine"
        return f"a {type(state).__name__} (not a CrowdState from Crowd.init) runs the XLA engine"
    if state.hot.dtype != np.float32:
        return f"state dtype {state.hot.dtype}: the fast path is float32"
    sharding = getattr(state.hot, "sharding", None)
    if sharding is not None and len(sharding.device_set) > 1:
        return "a state sharded over several devices runs the XLA engine"
    _, a, k = _dims(state)
    if a > MAX_SLOTS or k > MAX_ROWS:
        return f"slots {a} / window rows {k}: the fast path holds at most {MAX_SLOTS} / {MAX_ROWS}"
    return None


# --- the call ------------------------------------------------------------------------------

def _shape(code: str, n: int, a: int, k: int) -> tuple[int, ...]:
    """A frame field's shape from its per-character code ("", "A")."""
    dims = {"A": a, "K": k, "2": 2}
    return (n,) + tuple(dims[c] for c in code)


def _inputs(lib, prm, clip_tau0, state: S.CrowdState, cmds, dt, rate, xp=jnp):
    """The argument list in the layout's order (commands and parameters cast to their C types;
    ``xp``: jax.numpy inside jit, NumPy for the ctypes calls)."""
    lay = layout()
    n = rate.shape[0]
    args = []
    if not isinstance(state, S.CrowdState):
        raise TypeError(f"state: a {type(state).__name__}, the fast path needs a CrowdState (from Crowd.init)")
    for f in lay["state"]:
        x = getattr(state, f.name)
        if x.dtype != f.dtype:
            raise TypeError(f"state.{f.name}: dtype {x.dtype}, the fast path needs {f.dtype}")
        args.append(x)
    none = xp.zeros((n,), bool)
    for f in lay["commands"]:
        x = getattr(cmds, f.name)
        args.append(none if x is None else xp.asarray(x, f.dtype))
    for f in lay["library"]:
        x = clip_tau0 if f.name == "clip_tau0" else getattr(lib, f.name)
        args.append(xp.asarray(x, f.dtype))
    for f in lay["params"]:
        x = {"dt": dt, "rate": rate}.get(f.name)
        args.append(xp.asarray(getattr(prm, f.name) if x is None else x, f.dtype))
    return args


def _dims(state: S.CrowdState) -> tuple[int, int, int]:
    """``N, A, K`` of a stored state (from its blocks: ints is [N, 3A], rows [N, A K])."""
    n, w = state.ints.shape
    a = w // 3
    return n, a, state.rows.shape[1] // a


def frame(lib, prm, clip_tau0, state: S.CrowdState, cmds: S.Commands, dt, rate):
    """One crowd frame on the fast path (inside jit): ``(state, Frame)``, as the XLA engine's."""
    lay = layout()
    args = _inputs(lib, prm, clip_tau0, state, cmds, dt, rate)
    n, a, k = _dims(state)
    ns = len(lay["state"])
    outs = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in args[:ns]]
    outs += [jax.ShapeDtypeStruct(_shape(f.shape, n, a, k), f.dtype) for f in lay["frame"]]
    res = jax.ffi.ffi_call(TARGET, outs, input_output_aliases={i: i for i in range(ns)})(*args)
    new = dataclasses.replace(state, **{f.name: x for f, x in zip(lay["state"], res[:ns])})
    return new, S.Frame(**{f.name: x for f, x in zip(lay["frame"], res[ns:])})


def frame_numpy(lib, prm, clip_tau0, state: S.CrowdState, cmds: S.Commands, dt, rate):
    """The same frame through ctypes on NumPy copies (no jit): ``(state, frame dict)``.

    For debugging and tests: the state's blocks are copied, stepped in place, and returned
    as a :class:`CrowdState` of NumPy arrays, with the frame's fields by name.
    """
    lay = layout()
    ins = [np.ascontiguousarray(np.array(x)) for x in _inputs(lib, prm, clip_tau0, state, cmds, dt, rate)]
    n, a, k = _dims(state)
    ns = len(lay["state"])
    frame_out = [np.zeros(_shape(f.shape, n, a, k), f.dtype) for f in lay["frame"]]
    outs = ins[:ns] + frame_out
    ptr = lambda xs: (ctypes.c_void_p * len(xs))(*[x.ctypes.data for x in xs])  # noqa: E731
    c, l_ = lib.phases.shape
    dims = np.array([n, a, k, c, l_], np.int64)
    code = _load().dll.cs_frame_ptrs(ptr(ins), ptr(outs), dims.ctypes.data)
    if code != 0:
        raise ValueError(f"cs_frame_ptrs: error code {code}")
    return (S.CrowdState(**{f.name: x for f, x in zip(lay["state"], ins[:ns])}),
            {f.name: x for f, x in zip(lay["frame"], frame_out)})


# --- recording (synchronize) ------------------------------------------------------------

def records_available() -> bool:
    """Whether the loaded library can record (every library built from these sources can)."""
    return available() and _load().record_layout is not None


def _ptrs(xs):
    return (ctypes.c_void_p * len(xs))(*[x.ctypes.data for x in xs])


def run_recorded(lib, prm, clip_tau0, state: S.CrowdState, cmds: dict, dt, rate):
    """``F`` frames of a recording crowd on the compiled frame (through ctypes, no jit).

    What the XLA engine's recording frames give (``Crowd.step(..., record=True)`` from
    ``init(record=True)``), for the timelines of :func:`crowdsync.synchronize`.

    Args:
      lib, prm, clip_tau0: as :func:`frame`.
      state: a :class:`CrowdState` (from ``Crowd.init()``).
      cmds: the commands by field name, ``[F, N, ...]`` arrays (``spawn`` / ``despawn``
        may be left out).
      dt: the frames' ``dt`` (one value); rate: ``float32[N]``.

    Returns:
      ``(frames, records, current)``: the frames' fields by name ``[F, N, ...]`` (with
      ``join_offset`` and ``join_failed``), the step records by :class:`StepRecord` field
      ``[F, N, MAX_CROSSINGS + 1, ...]``, and the record of each character's step still
      running at the end ``[N, ...]`` (its duration ``u``).
    """
    loaded = _load()
    lay, rlay = loaded.layout, loaded.record_layout
    if rlay is None:
        raise BuildError(f"{loaded.path}: no cs_record_layout() (a library from an older source)")
    first = S.Commands(**{f.name: (cmds[f.name][0] if f.name in cmds else None) for f in lay["commands"]})
    rate = np.asarray(rate, np.float32)
    ins = [np.ascontiguousarray(np.array(x)) for x in _inputs(lib, prm, clip_tau0, state, first, dt, rate, xp=np)]
    n, a, k = _dims(state)
    f_count = next(iter(cmds.values())).shape[0]
    ns, nc = len(lay["state"]), len(lay["commands"])
    rows = S.MAX_CROSSINGS + 1
    dims_ = {"A": a, "K": k, "2": 2}
    per = lambda code, lead: lead + tuple(dims_[c] for c in code)  # noqa: E731
    commands = [np.ascontiguousarray(cmds[f.name], f.dtype) if f.name in cmds
                else np.zeros((f_count, n), f.dtype) for f in lay["commands"]]
    frames = [np.zeros(per(f.shape, (f_count, n)), f.dtype) for f in lay["frame"]]
    records = [np.zeros(per(f.shape, (f_count, n, rows)), f.dtype) for f in rlay["records"]]
    rstate = [np.zeros(per(f.shape, (n,)), f.dtype) for f in rlay["record_state"]]
    join_offset = np.zeros((f_count, n, a), np.float32)
    join_failed = np.zeros((f_count, n, a), np.int32)
    dims = np.array([n, a, k, *lib.phases.shape], np.int64)
    rs_p = _ptrs(rstate)
    ro = {f.name: x for f, x in zip(rlay["record_state"], rstate)}
    for i in range(f_count):
        ins[ns:ns + nc] = [c[i] for c in commands]
        outs = ins[:ns] + [x[i] for x in frames]
        code = loaded.dll.cs_frame_record_ptrs(_ptrs(ins), _ptrs(outs), rs_p, _ptrs([x[i] for x in records]),
                                               dims.ctypes.data)
        if code != 0:
            raise ValueError(f"cs_frame_record_ptrs: error code {code}")
        join_offset[i], join_failed[i] = ro["join_offset"], ro["join_failed"]
    current = [np.zeros(per(f.shape, (n, 1)), f.dtype) for f in rlay["records"]]
    code = loaded.dll.cs_current_record(_ptrs(ins), rs_p, _ptrs(current), dims.ctypes.data)
    if code != 0:
        raise ValueError(f"cs_current_record: error code {code}")
    out = {f.name: x for f, x in zip(lay["frame"], frames)}
    out.update(join_offset=join_offset, join_failed=join_failed)
    return (out, {f.name: x for f, x in zip(rlay["records"], records)},
            {f.name: x[:, 0] for f, x in zip(rlay["records"], current)})


# --- the pose stage ------------------------------------------------------------------------------

POSE_RIG = ("table", "root_table", "num_frames", "fps", "cyclic", "neutral", "offsets", "parent", "unorder")
POSE_INPUTS = ("root_xz", "heading", "prev_clip", "prev_tau", "prev_neutral_time", "started", "clip",
               "motion_time", "weight", "neutral_weight", "neutral_time", "rate", "dt", "scale", "given_xz",
               "given_heading")
POSE_OUTPUTS = ("positions", "rotations", "orientations", "next_xz", "next_heading")


def _parse_groups(text: str, call: str, header: str, expected: dict[str, tuple[str, ...]],
                  bare: tuple[str, ...] = ()) -> dict[str, tuple]:
    """A stage call's layout (``"group=name:type,...;..."``: ``call``'s string, declared in
    ``header``), its groups checked against ``expected`` (group -> names, the order the
    Python side passes the buffers in). Groups in ``bare`` list names only (no types)."""
    groups = {}
    for part in text.split(";"):
        group, fields = part.split("=")
        names = [f for f in fields.split(",") if f]
        groups[group] = (tuple(names) if group in bare else
                         tuple((n, np.dtype(_CTYPES[t])) for n, t in (f.split(":") for f in names)))
    for group, want in expected.items():
        got = tuple(n if isinstance(n, str) else n[0] for n in groups.get(group, ()))
        if got != want:
            raise BuildError(f"{call}: {group} {got}, expected {want} ({header} and fast/__init__.py "
                             "must list the same buffers)")
    return groups


def _parse_pose(text: str) -> dict[str, tuple[tuple[str, np.dtype], ...]]:
    """``cs_pose_layout()``'s groups, checked against :data:`POSE_RIG`, :data:`POSE_INPUTS`
    and :data:`POSE_OUTPUTS`."""
    return _parse_groups(text, "cs_pose_layout", "pose.h",
                         {"rig": POSE_RIG, "inputs": POSE_INPUTS, "outputs": POSE_OUTPUTS})


def pose_supports(slots: int, joints: int) -> str | None:
    """Why a rig of ``joints`` joints posed with ``slots`` slots cannot run on the compiled
    pose stage (None when it can)."""
    if slots > POSE_MAX_SLOTS:
        return f"slots {slots}: the compiled pose stage holds at most {POSE_MAX_SLOTS}"
    if joints > POSE_MAX_JOINTS:
        return f"joints {joints}: the compiled pose stage holds at most {POSE_MAX_JOINTS}"
    return None


def pose(rig: dict, inputs: dict, *, refine: int, given: bool) -> dict:
    """The pose stage of a crowd frame on the compiled CPU path (inside jit): one custom call.

    Args:
      rig: the :data:`POSE_RIG` arrays by name (see ``pose.h``).
      inputs: the :data:`POSE_INPUTS` arrays by name (``[N, ...]``, ``dt`` a scalar).
      refine: the blend's power steps; given: the root placed at ``given_xz`` /
        ``given_heading`` instead of the state's.

    Returns:
      The :data:`POSE_OUTPUTS` by name.
    """
    args, outs, _, _ = _pose_call(_load().pose_layout, rig, inputs)
    res = jax.ffi.ffi_call(POSE_TARGET, outs)(*args, refine=np.int32(refine), given=np.int32(bool(given)))
    return dict(zip(POSE_OUTPUTS, res))


def _pose_call(lay: dict, rig: dict, inputs: dict):
    """The pose call's arguments in its order, its results' shapes, and ``(N, J)``."""
    args = [jnp.asarray(rig[n], t) for n, t in lay["rig"]] + [jnp.asarray(inputs[n], t) for n, t in lay["inputs"]]
    n = args[len(lay["rig"]) + POSE_INPUTS.index("clip")].shape[0]
    j = args[POSE_RIG.index("offsets")].shape[1]
    shapes = {"positions": (n, j, 3), "rotations": (n, j, 4), "orientations": (n, j, 3, 3), "next_xz": (n, 2),
              "next_heading": (n,)}
    return args, [jax.ShapeDtypeStruct(shapes[nm], t) for nm, t in lay["outputs"]], n, j


def _constraints_outs(lay: dict, state_args: list, n: int, j: int) -> list:
    """The constraint call's results' shapes: the state's (as given), then its outputs."""
    shapes = {"out": (n, j, 3), "target": (n, 2, 3)}
    return ([jax.ShapeDtypeStruct(a.shape, a.dtype) for a in state_args]
            + [jax.ShapeDtypeStruct(shapes.get(nm, (n, 2)), t) for nm, t in lay["outputs"]])


# --- the constraint stage ------------------------------------------------------------------------

CONSTRAINTS_STATE = ("offset", "weight", "planted", "held", "lock_yaw", "roll", "heel_min", "low_min", "prev_feet",
                     "drop")
"""The constraint state's fields in the call's order (``crowdsync.pose.ConstraintState``'s)."""
CONSTRAINTS_INPUTS = ("positions", "support", "scale", "dt", "params", "legs")
CONSTRAINTS_OUTPUTS = ("out", "report_weight", "report_planted", "target", "miss", "stretch", "released",
                       "release_gap")
CONSTRAINTS_PARAMS = ("ease_in", "ease_out", "max_stretch", "heel_rise", "lift_height", "restore_time",
                      "restore_speed", "restore_speed_held", "max_drift", "root_tolerance", "slack", "follow_speed",
                      "hip_drop", "hip_reach", "hip_speed", "knee_soft", "knee_straight", "settle_height", "contact_height",
                      "contact_speed", "floor")
"""``crowdsync.pose.ConstraintParams``' fields, the order of the call's parameter buffer."""
CONSTRAINTS_MAX_FOOT = POSE_MAX_JOINTS  # the C++ CONS_MAX_FOOT: joints per foot at most


def _parse_constraints(text: str) -> dict[str, tuple]:
    """``cs_constraints_layout()``'s groups, checked against :data:`CONSTRAINTS_STATE`,
    :data:`CONSTRAINTS_INPUTS`, :data:`CONSTRAINTS_OUTPUTS` and :data:`CONSTRAINTS_PARAMS`."""
    return _parse_groups(text, "cs_constraints_layout", "constraints.h",
                         {"state": CONSTRAINTS_STATE, "inputs": CONSTRAINTS_INPUTS,
                          "outputs": CONSTRAINTS_OUTPUTS, "params": CONSTRAINTS_PARAMS}, bare=("params",))


def constraints_supports(legs, joints: int) -> str | None:
    """Why a skeleton of ``joints`` joints with legs ``legs`` (``crowdsync.pose.LegJoints``)
    cannot run on the compiled constraint stage (None when it can)."""
    p = len(legs.foot[0])
    if len(legs.foot[1]) != p or p < 2:
        return f"feet of {len(legs.foot[0])} / {len(legs.foot[1])} joints: the compiled constraint stage needs " \
               "both padded to one length of at least 2 (the ankle and one more)"
    if p > CONSTRAINTS_MAX_FOOT:
        return f"feet of {p} joints: the compiled constraint stage holds at most {CONSTRAINTS_MAX_FOOT}"
    idx = (*legs.hip, *legs.knee, *legs.ankle, *legs.toe, *legs.foot[0], *legs.foot[1])
    bad = [j for j in idx if not 0 <= j < joints]
    if bad:
        return f"leg joint {bad[0]} outside the skeleton's {joints} joints"
    return None


def constraints_legs(legs) -> np.ndarray:
    """The legs buffer of the constraint call: ``int32[8 + 2 P]`` (hip, knee, ankle, toe,
    left then right each; then each side's ``P`` foot joints)."""
    return np.asarray([*legs.hip, *legs.knee, *legs.ankle, *legs.toe, *legs.foot[0], *legs.foot[1]], np.int32)


def constraints(state: dict, inputs: dict) -> dict:
    """The constraint stage of a crowd frame on the compiled CPU path (inside jit): one custom call.

    Args:
      state: the :data:`CONSTRAINTS_STATE` arrays by name (``[N, ...]``, see ``constraints.h``).
      inputs: the :data:`CONSTRAINTS_INPUTS` arrays by name (``params``: one float32 per
        :data:`CONSTRAINTS_PARAMS` entry, in its order, ``legs``: :func:`constraints_legs`).

    Returns:
      The new state's fields and the :data:`CONSTRAINTS_OUTPUTS` by name.
    """
    lay = _load().constraints_layout
    args = [jnp.asarray(state[n], t) for n, t in lay["state"]] + [jnp.asarray(inputs[n], t) for n, t in lay["inputs"]]
    n, j = args[len(lay["state"])].shape[:2]
    outs = _constraints_outs(lay, args[:len(lay["state"])], n, j)
    res = jax.ffi.ffi_call(CONSTRAINTS_TARGET, outs)(*args)
    return dict(zip(CONSTRAINTS_STATE + CONSTRAINTS_OUTPUTS, res))


# --- the pose and the constraints in one call ------------------------------------------------------

def posed(rig: dict, inputs: dict, state: dict, cons: dict, *, refine: int, given: bool) -> dict:
    """:func:`pose` then :func:`constraints` of its positions as one custom call (inside jit):
    each block of characters is posed, then constrained (``ffi.cc``'s ``cs_posed``), so the
    positions pass between the two through the cache; the same arithmetic as the two calls.

    Args:
      rig, inputs, refine, given: as :func:`pose`'s.
      state: as :func:`constraints`'; cons: its inputs but ``positions`` (the pose's).

    Returns:
      The :data:`POSE_OUTPUTS`, then the constraint state's fields and the
      :data:`CONSTRAINTS_OUTPUTS`, by name.
    """
    loaded = _load()
    clay = loaded.constraints_layout
    args, outs, n, j = _pose_call(loaded.pose_layout, rig, inputs)
    cstate = [jnp.asarray(state[nm], t) for nm, t in clay["state"]]
    args += cstate + [jnp.asarray(cons[nm], t) for nm, t in clay["inputs"] if nm != "positions"]
    outs += _constraints_outs(clay, cstate, n, j)
    res = jax.ffi.ffi_call(POSED_TARGET, outs)(*args, refine=np.int32(refine), given=np.int32(bool(given)))
    return dict(zip(POSE_OUTPUTS + CONSTRAINTS_STATE + CONSTRAINTS_OUTPUTS, res))
