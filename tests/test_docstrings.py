"""Every public callable has a numpydoc docstring that matches its signature.

Modelled on python-control's ``docstrings_test.py``: walk the public API (the names in
``cdpr_damping.__all__`` and in the ``__all__`` of every public module, i.e. every module of
the package whose dotted name has no component starting with ``_``), and for each function,
class and public method defined in the package check with :mod:`numpydoc.validate` that

* it has a docstring (``GL08``) in numpydoc form: known sections (``GL06``) in numpydoc's
  order (``GL07``);
* its ``Parameters`` section documents exactly the arguments of its signature: none missing
  (``PR01``), none extra (``PR02``), in the signature's order (``PR03``), each as
  ``name : type`` (``PR04``); ``*args`` / ``**kwargs`` are documented by name
  (``**fields``);
* it has a ``Returns`` section when it returns something (``RT01``; ``Yields`` for a
  generator, ``YD01``).

A class is checked against its constructor. A dataclass (or a NamedTuple) may document its
fields under ``Attributes`` instead of ``Parameters`` (a record a user receives more than
builds); then
every constructor argument must be there, and every name there must be an attribute of the
class. Properties are attributes, not callables, and are not checked.

Violations in modules that other engineers are changing are listed in :data:`KNOWN`, an
explicit allow-list to shrink: fix the docstring, delete its line. ``test_known_is_current``
fails on a line whose violation is gone, so the list never hides a regression.

Run ``python tests/test_docstrings.py`` to print every violation, allowed or not.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re
import sys
import warnings
from pathlib import Path

import pytest

npv = pytest.importorskip("numpydoc.validate")

import cdpr_damping  # noqa: E402

#: The numpydoc checks enforced (see the module docstring).
CODES: frozenset[str] = frozenset(
    {"GL06", "GL07", "GL08", "PR01", "PR02", "PR03", "PR04", "RT01", "YD01"})

#: Modules that cannot be imported without an optional extra are skipped when it is missing.
OPTIONAL_MODULES: dict[str, str] = {}

# -- known violations (modules owned by other engineers; shrink this list) --------------------
# Key: the object's canonical name (module.qualname); value: the numpydoc codes it may fail.
# GL08 no docstring; PR01 arguments not documented; PR02 documented arguments that do not
# exist; PR03 documented out of order; PR04 no type; RT01 no Returns section.
KNOWN: dict[str, set[str]] = {}


def _package_modules() -> list[str]:
    """Dotted names of the package's public modules (no ``_`` component)."""
    names = [cdpr_damping.__name__]
    for info in pkgutil.walk_packages(cdpr_damping.__path__, cdpr_damping.__name__ + "."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def _ours(obj: object) -> bool:
    return getattr(obj, "__module__", "").split(".")[0] == cdpr_damping.__name__


def _canonical(obj: object) -> str:
    return f"{obj.__module__}.{obj.__qualname__}"


def _own_constructor(cls: type) -> bool:
    """Whether the class defines its constructor (else it is documented where it is defined:
    ``object``, ``Exception``, a protocol, or a base class of the package)."""
    if getattr(cls, "_is_protocol", False):
        return False
    return "__init__" in cls.__dict__ or "__new__" in cls.__dict__


def _methods(cls: type) -> list[tuple[str, object]]:
    """Public methods defined in ``cls`` itself (functions, class and static methods)."""
    out = []
    for name, raw in cls.__dict__.items():
        if name.startswith("_"):
            continue
        if isinstance(raw, staticmethod | classmethod) or inspect.isfunction(raw):
            out.append((f"{_canonical(cls)}.{name}", getattr(cls, name)))
    return out


def public_objects() -> dict[str, object]:
    """Canonical name -> object, for every public callable of the package."""
    found: dict[str, object] = {}
    for modname in _package_modules():
        try:
            module = importlib.import_module(modname)
        except ImportError:
            if modname in OPTIONAL_MODULES:
                continue
            raise
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)) or not _ours(obj):
                continue
            found[_canonical(obj)] = obj
            if inspect.isclass(obj):
                found.update(_methods(obj))
    return dict(sorted(found.items()))


def _attributes_rule(cls: type, validator) -> list[tuple[str, str]]:
    """The dataclass rule: constructor arguments documented under Attributes."""
    documented = set(validator.doc_parameters)
    attributes = {part for names, _, _ in validator.doc["Attributes"]
                  for part in names.split(", ")}
    if not attributes:
        return []
    errs = []
    missing = set(validator.signature_parameters) - documented - attributes
    if missing:
        errs.append(("PR01", f"Parameters {missing} not documented (Parameters or Attributes)"))
    fields = ({f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls)
              else set(getattr(cls, "_fields", ())))
    unknown = {a for a in attributes if not hasattr(cls, a) and a not in fields}
    if unknown:
        errs.append(("PR02", f"Attributes {unknown} are not attributes of the class"))
    return errs


def violations(name: str, obj: object) -> list[tuple[str, str]]:
    """The enforced numpydoc errors of one object, as ``(code, message)``."""
    target = obj.__func__ if inspect.ismethod(obj) else obj  # a classmethod: its function
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numpydoc warns on what the codes below report
        doc = npv.get_doc_object(target)
        validator = npv.Validator(doc)
        result = npv.validate(doc)
    errs = [(code, msg) for code, msg in result["errors"] if code in CODES]
    if inspect.isclass(obj):
        if not _own_constructor(obj):
            errs = [e for e in errs if not e[0].startswith("PR")]
        elif ((dataclasses.is_dataclass(obj) or hasattr(obj, "_fields"))  # or a NamedTuple
              and "Attributes" in validator.section_titles):
            errs = [e for e in errs if e[0] not in ("PR01", "PR03")]
            errs += _attributes_rule(obj, validator)
    return errs


OBJECTS = public_objects()


@pytest.mark.parametrize("name", list(OBJECTS))
def test_docstring(name: str) -> None:
    errs = [(c, m) for c, m in violations(name, OBJECTS[name]) if c not in KNOWN.get(name, ())]
    assert not errs, f"{name}: " + "; ".join(f"{c} {m}" for c, m in errs)


def test_known_is_current() -> None:
    """Every allow-listed violation still exists (delete the line once it is fixed)."""
    stale = []
    for name, codes in KNOWN.items():
        if name not in OBJECTS:
            stale.append(f"{name}: no longer a public callable")
            continue
        have = {c for c, _ in violations(name, OBJECTS[name])}
        stale += [f"{name}: {c} is fixed" for c in sorted(codes - have)]
    assert not stale, "remove from KNOWN: " + "; ".join(stale)


def test_walk_finds_the_public_api() -> None:
    """The walk sees what a user imports from the package itself."""
    for name in ("load_robot", "load_scenario", "simulate", "linearize", "solve_miqp",
                 "make_solver", "evaluate", "compare"):
        assert _canonical(getattr(cdpr_damping, name)) in OBJECTS
    assert "cdpr_damping.controllers.mpc.MPCController.step" in OBJECTS


# -- the published API pages ------------------------------------------------------------------
DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.mark.skipif(not (DOCS / "api").is_dir(), reason="no docs/api in this checkout")
def test_every_public_module_has_an_api_page() -> None:
    """Each public module is rendered (``::: module``) on a page of ``docs/api`` in the nav,
    and every name of ``cdpr_damping.__all__`` is in the table of ``docs/api/index.md``."""
    pages = {p.name: p.read_text() for p in (DOCS / "api").glob("*.md")}
    rendered = {m for text in pages.values() for m in re.findall(r"^::: ([\w.]+)", text, re.M)}
    missing = [m for m in _package_modules() if m != cdpr_damping.__name__ and m not in rendered]
    assert not missing, (f"public modules without an API page: {missing}; add a page "
                         "docs/api/NAME.md with '::: MODULE' and list it in mkdocs.yml's nav")
    nav = (DOCS.parent / "mkdocs.yml").read_text()
    unlisted = [name for name in pages if f"api/{name}" not in nav]
    assert not unlisted, f"API pages not in mkdocs.yml's nav: {unlisted}"
    index = pages.get("index.md", "")
    absent = [n for n in cdpr_damping.__all__ if n != "__version__" and f"[`{n}`]" not in index]
    assert not absent, f"names of cdpr_damping.__all__ missing from docs/api/index.md: {absent}"


if __name__ == "__main__":  # pragma: no cover - a report for humans
    total = 0
    for name, obj in OBJECTS.items():
        for code, msg in violations(name, obj):
            mark = "known" if code in KNOWN.get(name, ()) else "NEW"
            print(f"{mark:5s} {name}  {code} {msg}")
            total += 1
    print(f"{len(OBJECTS)} objects, {total} violations", file=sys.stderr)
