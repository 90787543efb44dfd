"""Writes the API pages of the documentation site (docs/pages/api/*.md) from the package's faces.

Every public name of ``crowdsync`` (read from ``crowdsync/__init__.pyi``) and of its
namespaces (read from each ``__init__.py``) is rendered by mkdocstrings from the module that
defines it, one section per defining module, in the order the face lists them. The faces
re-export with ``from ._module import Name as Name``, which griffe does not count as
public, so the pages name each object explicitly. Run it after changing a face:

    python docs/api_pages.py          # rewrites the pages
    python docs/api_pages.py --check  # exit 1 if a page is not what it would write
"""

from __future__ import annotations

import ast
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = pathlib.Path(__file__).resolve().parent / "pages" / "api"

NAMESPACES = {  # page -> (dotted name, face file, title, one line)
    "crowdsync": ("crowdsync", "crowdsync/__init__.pyi", "crowdsync: the synchronizer",
                  ("The phase algebra, clips, the crowd engine, the one-character timeline, events, "
                  "the warp and the layered weights.")),
    "motion": ("crowdsync.motion", "crowdsync/motion/__init__.py", "crowdsync.motion",
               ("Files to clips: BVH and ASF/AMC readers, skeletons, foot contacts and support "
               "phases, the built-in clips.")),
    "pose": ("crowdsync.pose", "crowdsync/pose/__init__.py", "crowdsync.pose",
             ("Posing: the rotation pose, the position blend, support constraints, leg IK and the "
             "foot-skating metrics.")),
    "tracks": ("crowdsync.tracks", "crowdsync/tracks/__init__.py", "crowdsync.tracks",
               "A crowd simulator's agent paths: read, write, play with the synchronized crowd."),
    "export": ("crowdsync.export", "crowdsync/export/__init__.py", "crowdsync.export",
               "Files out: BVH, glTF, USD and the play table."),
    "samples": ("crowdsync.samples", "crowdsync/samples/__init__.py", "crowdsync.samples",
                "The sample files that ship with crowdsync."),
    "plot": ("crowdsync.plot", "crowdsync/plot.py", "crowdsync.plot",
             "Matplotlib figures of timelines, warps, feet and budgets."),
}


def groups(face: pathlib.Path) -> list[tuple[str, list[str]]]:
    """``[(defining module, [public names])]`` in the order of the face's re-exports."""
    tree = ast.parse(face.read_text(encoding="utf-8"))
    out = []
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level and node.module:
            names = [a.asname or a.name for a in node.names if not (a.asname or a.name).startswith("_")]
            if names:
                out.append((node.module.split(".")[-1].lstrip("_"), names))
    return out


def page(key: str) -> str:
    dotted, face, title, line = NAMESPACES[key]
    lines = [f"# {title}", "", line, ""]
    found = groups(ROOT / face) if face.endswith(("__init__.py", ".pyi")) else []
    if key == "samples" or not found:  # a plain module (plot, samples): its own members
        lines += [f"::: {dotted}", "    options:", "      show_root_heading: false", ""]
        return "\n".join(lines)
    lines += [f"::: {dotted}", "    options:", "      show_root_heading: false", "      members: false", ""]
    for module, names in found:
        lines += [f"## {module}", ""]
        for name in names:
            lines += [f"::: {dotted}.{name}", "    options:", "      heading_level: 3", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    check = "--check" in (sys.argv[1:] if argv is None else argv)
    stale = []
    for key in NAMESPACES:
        target = PAGES / f"{key}.md"
        text = page(key)
        if check:
            if not target.is_file() or target.read_text(encoding="utf-8") != text:
                stale.append(str(target.relative_to(ROOT)))
        else:
            target.write_text(text, encoding="utf-8")
    if stale:
        print("out of date (run python docs/api_pages.py): " + ", ".join(stale))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
