"""A griffe extension: docstrings of the native module from the module itself.

The classes and functions of ``uupl._uupl`` are written in Rust; their numpy-style
docstrings are compiled into the extension module, and their signatures and types are in
the stub ``_uupl.pyi``. griffe reads the stub statically (signatures, annotations); this
extension imports the installed module and gives every object of the stub that has no
docstring the one the native object carries, so the API pages show both.
"""

from __future__ import annotations

import importlib
import textwrap
from typing import Any

import griffe

NATIVE = "uupl._uupl"


class NativeDocstrings(griffe.Extension):
    """Fill missing docstrings of ``uupl._uupl`` from the imported module, and give its
    classes an ``__init__`` signature."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if pkg.name != "uupl":
            return
        native = importlib.import_module(NATIVE)
        _fill(pkg["_uupl"], native, loader)


def _fill(obj: griffe.Object, runtime: Any, loader: griffe.GriffeLoader) -> None:
    for name, member in obj.members.items():
        if member.is_alias or name.startswith("__"):
            continue
        value = getattr(runtime, name, None)
        if value is None:
            continue
        if member.docstring is None:
            doc = getattr(value, "__doc__", None)
            # a property's or a data attribute's type docstring is not its own
            if isinstance(doc, str) and doc.strip() and not _inherited(value, doc):
                member.docstring = griffe.Docstring(
                    _notes_after_parameters(doc), parent=member, parser=loader.docstring_parser,
                    parser_options=loader.docstring_options)
        if member.is_class:
            _constructor_as_init(member)
            _fill(member, value, loader)


def _constructor_as_init(cls: griffe.Class) -> None:
    """pyo3 classes are built by ``__new__``; griffe reads a class's signature (and checks
    its docstring's parameters) from ``__init__``, so give it one with ``__new__``'s
    parameters."""
    new = cls.members.get("__new__")
    if "__init__" in cls.members or not isinstance(new, griffe.Function):
        return
    params = list(new.parameters)
    if params and params[0].name == "cls":
        params[0] = griffe.Parameter("self", kind=params[0].kind)
    init = griffe.Function("__init__", lineno=new.lineno, endlineno=new.endlineno,
                           parameters=griffe.Parameters(*params), returns="None")
    cls.set_member("__init__", init)


def _notes_after_parameters(doc: str) -> str:
    """numpydoc ends a section only at the next heading, so a plain paragraph after a
    ``Parameters`` list would be read as more parameters: give it a ``Notes`` heading."""
    lines = textwrap.dedent(doc).split("\n")
    out: list[str] = []
    section = ""
    for i, line in enumerate(lines):
        underline = i + 1 < len(lines) and set(lines[i + 1].strip()) == {"-"}
        if underline:
            section = line.strip()
        elif (section in ("Parameters", "Returns", "Raises") and line and not line[0].isspace()
              and " : " not in line and i > 0 and not lines[i - 1].strip()
              and not set(line.strip()) <= {"-"}):
            out += ["Notes", "-----"]
            section = "Notes"
        out.append(line)
    return "\n".join(out)


def _inherited(value: Any, doc: str) -> bool:
    """True for a docstring that belongs to the value's type (``int``, ``tuple``...)."""
    return not callable(value) and not isinstance(value, property) and doc == type(value).__doc__
