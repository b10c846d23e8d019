"""Every parameter of the public API is named in its numpydoc docstring.

For every module of subsim, every function or class in its ``__all__`` that subsim defines:

- a function, and each public method of a class (``__call__`` included), names every
  parameter of its signature except ``self``/``cls`` in its "Parameters" (or "Other
  Parameters") section;
- a class's constructor parameters are named in the class docstring's "Parameters",
  "Other Parameters" or "Attributes" section (dataclasses document their fields as
  Attributes), or in the "Parameters" section of ``__init__``'s own docstring.

The docstrings are parsed here, without Sphinx: a section is a title line underlined with
dashes; an entry is a line at the section's indentation, ``name : type``, ``a, b : type``,
``*args`` or ``**kwargs``.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest

import subsim

PARAMETER_SECTIONS = ("Parameters", "Other Parameters")
CONSTRUCTOR_SECTIONS = PARAMETER_SECTIONS + ("Attributes",)

_ENTRY = re.compile(r"^(?P<names>\*{0,2}[A-Za-z_]\w*(?:\s*,\s*\*{0,2}[A-Za-z_]\w*)*)\s*(?::.*)?$")


def _modules() -> list[str]:
    names = [subsim.__name__]
    for info in pkgutil.walk_packages(subsim.__path__, prefix=subsim.__name__ + "."):
        names.append(info.name)
    return sorted(names)


def sections(doc: str | None) -> dict[str, list[str]]:
    """The numpydoc sections of a docstring: title -> its lines (dedented, blank lines kept)."""
    lines = inspect.cleandoc(doc or "").splitlines()
    found: dict[str, list[str]] = {}
    title = None
    i = 0
    while i < len(lines):
        line = lines[i]
        underline = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if line.strip() and underline and set(underline) == {"-"} and len(underline) >= len(line.strip()) - 1:
            title = line.strip()
            found[title] = []
            i += 2
            continue
        if title is not None:
            found[title].append(line)
        i += 1
    return found


def documented_names(doc: str | None, titles: tuple[str, ...]) -> set[str]:
    """The parameter names listed in the given sections of a numpydoc docstring."""
    names: set[str] = set()
    for title, lines in sections(doc).items():
        if title not in titles:
            continue
        body = [line for line in lines if line.strip()]
        if not body:
            continue
        indent = min(len(line) - len(line.lstrip()) for line in body)
        for line in body:
            if len(line) - len(line.lstrip()) != indent:
                continue
            match = _ENTRY.match(line.strip())
            if match:
                names.update(part.strip().lstrip("*") for part in match["names"].split(","))
    return names


def _parameters(func) -> list[str]:
    try:
        signature = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    # a leading underscore marks a private argument (e.g. a dataclass's cache field)
    return [p.name for p in signature.parameters.values() if p.name not in ("self", "cls") and not p.name.startswith("_")]


def _defined_in_subsim(obj) -> bool:
    return getattr(obj, "__module__", "").split(".")[0] == subsim.__name__


def _own_init(cls):
    """The ``__init__`` (or ``__new__``) that builds ``cls``, if subsim wrote one; else None."""
    for klass in cls.__mro__:
        if not _defined_in_subsim(klass):
            continue
        for name in ("__init__", "__new__"):
            if name in vars(klass) and inspect.isfunction(inspect.unwrap(vars(klass)[name])):
                return getattr(cls, name)
    return None


def _public_methods(cls):
    for name, member in inspect.getmembers(cls):
        if name.startswith("_") and name != "__call__":
            continue
        raw = inspect.getattr_static(cls, name)
        if isinstance(raw, (staticmethod, classmethod)):
            raw = raw.__func__
        if inspect.isfunction(raw) and _defined_in_subsim(raw):
            yield name, member


def _gaps_of_function(label: str, func) -> list[str]:
    doc = inspect.getdoc(func)
    listed = documented_names(doc, PARAMETER_SECTIONS)
    missing = [p for p in _parameters(func) if p not in listed]
    return [f"{label}: {', '.join(missing)}"] if missing else []


def _gaps_of_class(label: str, cls) -> list[str]:
    gaps = []
    builder = _own_init(cls)
    if builder is not None or dataclasses.is_dataclass(cls):
        params = _parameters(cls)
        listed = documented_names(inspect.getdoc(cls), CONSTRUCTOR_SECTIONS)
        if builder is not None and builder.__doc__:
            listed |= documented_names(builder.__doc__, PARAMETER_SECTIONS)
        missing = [p for p in params if p not in listed]
        if missing:
            gaps.append(f"{label}(): {', '.join(missing)}")
    for name, method in _public_methods(cls):
        gaps.extend(_gaps_of_function(f"{label}.{name}", method))
    return gaps


def _public_objects():
    """(module, qualified name, object) for each function or class subsim defines and exports."""
    seen = set()
    for module_name in _modules():
        module = importlib.import_module(module_name)
        for name in getattr(module, "__all__", ()):
            obj = inspect.getattr_static(module, name, None)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)) or not _defined_in_subsim(obj):
                continue
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            yield obj.__module__, f"{obj.__module__}.{obj.__qualname__}", obj


def undocumented_parameters() -> dict[str, list[str]]:
    """Gaps by the module that defines them: ``"module.function: a, b"`` lines."""
    gaps: dict[str, list[str]] = {}
    for module, label, obj in _public_objects():
        found = _gaps_of_class(label, obj) if inspect.isclass(obj) else _gaps_of_function(label, obj)
        if found:
            gaps.setdefault(module, []).extend(found)
    return gaps


def _report(gaps: dict[str, list[str]], title: str) -> str:
    lines = [line for _, found in sorted(gaps.items()) for line in found]
    return "\n".join([title] + [f"  {line}" for line in lines]) if lines else ""


def test_public_parameters_are_documented():
    message = _report(undocumented_parameters(),
                      "Undocumented parameters (name each in its docstring's Parameters section):")
    assert not message, message


# --- the parser itself ---------------------------------------------------------------

DOC = """Summary.

Parameters
----------
a, b : float
    Two numbers.
    c : not a parameter (indented further)
*args
    Positional.
**kwargs : dict
    Keywords.
name
    No type.

Attributes
----------
field : int
    A field.

Returns
-------
out : float
    Not a parameter.
"""


def test_parser_reads_numpydoc_entries():
    assert documented_names(DOC, PARAMETER_SECTIONS) == {"a", "b", "args", "kwargs", "name"}
    assert documented_names(DOC, CONSTRUCTOR_SECTIONS) == {"a", "b", "args", "kwargs", "name", "field"}
    assert documented_names("No sections.", PARAMETER_SECTIONS) == set()


@pytest.mark.parametrize("doc, expected", [
    ("S.\n\nParameters\n----------\nx : int\n", {"x"}),
    ("S.\n\n    Parameters\n    ----------\n    x : int\n        text\n    y\n", {"x", "y"}),
    ("S.\n\nReturns\n-------\nx : int\n", set()),
])
def test_parser_sections(doc, expected):
    assert documented_names(doc, PARAMETER_SECTIONS) == expected
