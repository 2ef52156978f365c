"""A griffe extension for the API pages: the docstrings' Sphinx roles (``:func:`~tasks.x.f```, ``:class:`X```,
``:mod:``, ``:meth:``, ``:attr:``, ``:data:``, ``:exc:``) become inline code, as Sphinx would show them (``~``
keeps the last name only), instead of the raw role. Named in ``mkdocs.yml`` (mkdocstrings' python options)."""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:func|class|mod|meth|attr|data|exc|obj|const):`(~?)([^`]+)`")


def plain(text: str) -> str:
    """``:func:`~a.b.c``` → ```c```, ``:mod:`a.b``` → ```a.b```."""
    return _ROLE.sub(lambda m: "`" + (m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2)) + "`", text)


class SphinxRoles(griffe.Extension):
    def on_object(self, *, obj: Any, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = plain(obj.docstring.value)
