"""Griffe extension: the package's reStructuredText markup rendered as Markdown links.

The docstrings are numpydoc (reStructuredText), the site is Markdown. This extension turns

* the cross-reference roles ``:func:`name```, ``:class:`~pkg.mod.Name``` ... into links to
  the API pages (optional references: a target the site does not document renders as code,
  without a warning), resolved in the scope of the object the docstring belongs to;
* a paragraph ending in ``::`` (a literal block follows) into one ending in ``:``;
* a ``.. math::`` directive into the indented (code) block that follows it;
* a numpydoc type with a shape (``ndarray, shape (n, n)``), which griffe would read as a
  Python tuple and print in parentheses, back into the text written;
* a dataclass field's ``default_factory`` (a lambda in the signature) into ``<factory>``, as
  :mod:`dataclasses` writes it.

It changes what the site shows, never the code.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(func|class|meth|mod|data|attr|exc|obj):`(~?)([\w.]+)(\(\))?`")


def _target(obj: griffe.Object, name: str) -> str | None:
    """Full path of ``name`` as seen from ``obj`` (None if it is not the package's)."""
    head, _, rest = name.lstrip(".").partition(".")
    scope: griffe.Object | None = obj
    while scope is not None:
        try:
            path = scope.resolve(head)
        except (griffe.NameResolutionError, ValueError, AttributeError):
            scope = scope.parent
            continue
        return f"{path}.{rest}" if rest else path
    return None


def _convert(obj: griffe.Object, text: str) -> str:
    def role(match: re.Match) -> str:
        kind, tilde, name, parens = match.groups()
        shown = name.rsplit(".", 1)[-1] if tilde else name.lstrip(".")
        if kind in ("func", "meth"):
            shown += "()"
        elif parens:
            shown += parens
        target = name if name.startswith("cdpr_damping") else _target(obj, name)
        if target is None:
            return f"`{shown}`"
        return f'<autoref identifier="{target}" optional><code>{shown}</code></autoref>'

    text = _ROLE.sub(role, text)
    text = re.sub(r"^[ \t]*\.\. math::[ \t]*\n", "", text, flags=re.M)
    text = re.sub(r"(\S)::[ \t]*$", r"\1:", text, flags=re.M)
    text = re.sub(r"^[ \t]*::[ \t]*$", "", text, flags=re.M)
    return text


_SECTIONS = ("parameters", "other_parameters", "attributes", "returns", "yields", "receives")


def _fix_defaults(obj: griffe.Object) -> None:
    init = obj.members.get("__init__") if obj.is_class else None
    for func in (obj, init):
        if func is not None and getattr(func, "is_function", False):
            for param in func.parameters:
                if param.default is not None and "lambda" in str(param.default):
                    param.default = "<factory>"


def _fix_types(obj: griffe.Object) -> None:
    for section in obj.docstring.parsed:
        if section.kind.value not in _SECTIONS or not isinstance(section.value, list):
            continue
        for item in section.value:
            annotation = getattr(item, "annotation", None)
            if type(annotation).__name__ == "ExprTuple":
                text = re.sub(r"(\w)\(", r"\1 (", str(annotation))
                item.annotation = text[1:-1] if text.startswith("(") else text


class RstToMarkdown(griffe.Extension):
    """Rewrite every docstring of the package once it is completely loaded.

    List it after griffe's ``dataclasses`` extension (``mkdocs.yml``): the constructors of
    the dataclasses must exist when the docstrings are parsed here.
    """

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        """Convert the docstrings of ``pkg`` and of everything in it."""
        seen: set[int] = set()

        def visit(obj: griffe.Object) -> None:
            if id(obj) in seen:
                return
            seen.add(id(obj))
            if not obj.is_alias:
                _fix_defaults(obj)
            if obj.docstring is not None:
                obj.docstring.value = _convert(obj, obj.docstring.value)
                _fix_types(obj)
            for member in obj.members.values():
                if not member.is_alias:
                    visit(member)

        visit(pkg)
