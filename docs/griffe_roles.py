"""A griffe extension for the documentation site: Sphinx roles in docstrings as inline code.

The docstrings name other objects the Sphinx way (``:class:`~crowdsync.ClipLibrary```,
``:func:`synchronize```), which mkdocstrings would print as they are. This turns each role
into inline code of the name as a reader would write it (``ClipLibrary``, ``synchronize``),
without a link: a link that does not resolve would fail the strict build.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|obj|exc|const):`(~?)([^`]+)`")


def plain(text: str) -> str:
    """``text`` with every Sphinx role replaced by inline code of its name."""
    def sub(m):
        name = m.group(2).strip()
        if m.group(1):  # ~a.b.C: show C
            name = name.rsplit(".", 1)[-1]
        return f"`{name}`"
    return ROLE.sub(sub, text)


class SphinxRoles(griffe.Extension):
    """Rewrites the docstring of every object as it is loaded."""

    def on_object(self, *, obj, **kwargs) -> None:  # griffe hook
        if obj.docstring is not None:
            obj.docstring.value = plain(obj.docstring.value)

    def on_package(self, *, pkg, **kwargs) -> None:  # griffe hook: the package itself
        self.on_object(obj=pkg)
