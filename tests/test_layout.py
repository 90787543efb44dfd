"""The layout, read from the imports: one folder per layer, importing downward only.

Every ``import`` in ``crowdsync/`` (at module level or inside a function) is read with
:mod:`ast`; nothing is executed. The layers, bottom up, are the table :data:`LAYERS`; a
module may import its own folder and the layers below its own, never one above, never in
a circle, and never another module's private ``_name`` or a private module of another
namespace (``crowdsync.pose._rigpose`` is the pose's; ``crowdsync._engine`` belongs to the
whole package).
"""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "crowdsync"

LAYERS = {  # folder (or module) -> layer; higher layers may import lower ones
    "crowdsync._xla": 0,
    "crowdsync._version": 0,
    "crowdsync.samples": 0,  # names the shipped sample files; imports nothing
    "crowdsync._engine": 1,
    "crowdsync._geometry": 1,
    "crowdsync.motion": 2,
    "crowdsync.pose": 3,
    "crowdsync.tracks": 4,
    "crowdsync.export": 4,
    "crowdsync.plot": 5,
    "crowdsync._cli": 6,
    "crowdsync": 7,  # the package's face (__init__.py, __main__.py)
}


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_package(module: str) -> bool:
    return MODULES[module].name == "__init__.py"


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if _is_package(module) else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(module: str) -> list[tuple[str, str | None, int]]:
    """``(target module, imported name or None, line)`` for every crowdsync import of ``module``."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            src = _resolve(module, node)
            if not src.startswith("crowdsync"):
                continue
            for alias in node.names:
                full = f"{src}.{alias.name}"
                if full in MODULES:
                    out.append((full, None, node.lineno))
                else:
                    out.append((src, alias.name, node.lineno))
        elif isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names if a.name.startswith("crowdsync")]
    return out


def layer_of(module: str) -> str:
    """The folder (key of :data:`LAYERS`) a module belongs to."""
    best = max((k for k in LAYERS if module == k or module.startswith(k + ".")), key=len)
    return best


def _private_module_of_other_namespace(importer: str, target: str) -> bool:
    parts = target.split(".")
    for i in range(2, len(parts)):  # crowdsync.<ns>._mod...: private to crowdsync.<ns>
        if parts[i].startswith("_") and not parts[i].startswith("__"):
            owner = ".".join(parts[:i])
            return not (importer == owner or importer.startswith(owner + "."))
    return False


def test_every_module_has_a_layer():
    assert all(layer_of(m) for m in MODULES)
    assert set(LAYERS) - {"crowdsync"} <= {layer_of(m) for m in MODULES}


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_and_stay_public(module):
    mine = layer_of(module)
    for target, name, line in imports(module):
        where = f"{MODULES[module].relative_to(ROOT.parent)}:{line} imports {target}" + (f".{name}" if name else "")
        theirs = layer_of(target)
        if theirs != mine:
            assert LAYERS[theirs] < LAYERS[mine], f"{where}: climbs from layer {mine} to {theirs}"
        if name is not None:
            assert not (name.startswith("_") and not name.startswith("__")), f"{where}: a private name"
        assert not _private_module_of_other_namespace(module, target), \
            f"{where}: a private module of another namespace (import its package's public face)"


def test_no_circles_between_modules():
    graph = {m: sorted({t for t, _, _ in imports(m) if t in MODULES and t != m}) for m in MODULES}
    # A package's face imports its own modules to re-export them; that is no circle.
    for m in graph:
        graph[m] = [t for t in graph[m] if not (_is_package(t) and m.startswith(t + "."))]
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in graph[m]:
            if state.get(t) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_top_level_is_the_synchronizer():
    import crowdsync as cs

    names = [n for n in dir(cs) if not n.startswith("_")]
    assert 45 <= len(names) <= 60, len(names)
    assert {"motion", "pose", "tracks", "export", "plot", "samples"} <= set(names)
    for n in cs.__all__:
        assert getattr(cs, n) is not None, n


def test_old_top_level_names_warn_and_still_work():
    import crowdsync as cs

    for old, space in (("read_bvh", "motion"), ("pose_frame", "pose"), ("read_tracks", "tracks"),
                       ("write_gltf", "export")):
        with pytest.warns(DeprecationWarning, match=rf"crowdsync\.{space}\.{old}"):
            value = getattr(cs, old)
        assert value is getattr(getattr(cs, space), old)
    # The position blend's old top-level names point at its private module, which says so.
    from crowdsync.pose import _positions
    with pytest.warns(DeprecationWarning, match="no longer public"):
        assert cs.animate is _positions.animate
    assert not hasattr(cs.pose, "animate") and not hasattr(cs.pose, "PoseLibrary")
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        cs.nonsense  # noqa: B018


def test_import_crowdsync_loads_no_jax():
    code = "import sys, crowdsync; print('jax' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
