"""The configuration reference, generated from the configuration dataclasses.

Every key of the three files (the service file, `rov_companion.daemon.config.ServiceConfig`;
the vehicle file, `VehicleConfig`; the SITL file, `sitl.config.SitlConfig`) with its type, its
default and what it does: the attribute docstring written directly below the field
(a string statement, "What it does [unit]."). `python -m tests.config_reference` writes the
reference between the ``config-reference`` markers of docs/reference/configuration.md
(`--print` to only show it; `--missing` to list the keys without a description);
tests/unit/test_config_reference.py checks that the committed page is what it writes and that
every key has a description.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import sys
import textwrap
import types
import typing
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rov_companion.daemon.config import ServiceConfig, VehicleConfig
from sitl.config import SitlConfig
from tests.results_pages import write_section

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "reference" / "configuration.md"
BEGIN = "<!-- config-reference begin -->"
END = "<!-- config-reference end -->"

# (title, the file's root dataclass, where it is read)
FILES: tuple[tuple[str, type, str], ...] = (
    ("Service file (`configs/service.yaml`)", ServiceConfig, "rov_companion/daemon/config.py"),
    ("Vehicle file (`configs/vehicles/*.yaml`)", VehicleConfig, "rov_companion/daemon/config.py"),
    ("SITL file (`configs/sitl.yaml`, `configs/worlds/*.yaml`)", SitlConfig, "sitl/config.py"),
)
# Keys the loader takes apart from the dataclass field (`vehicle`: a path or an inline
# mapping, described in the page's text) or sets itself (`base_dir`: the file's folder).
SKIP: frozenset[tuple[type, str]] = frozenset(
    {(ServiceConfig, "vehicle"), (ServiceConfig, "base_dir")}
)


@dataclass(frozen=True)
class Key:
    path: str
    type: str
    default: str
    doc: str
    owner: str  # the dataclass that declares the field


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of `cls`'s fields (its own and its bases')."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0]
        assert isinstance(body, ast.ClassDef)
        stmts = body.body
        for here, after in itertools.pairwise(stmts):
            if (
                isinstance(here, ast.AnnAssign)
                and isinstance(here.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                out[here.target.id] = " ".join(after.value.value.split())
    return out


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is types.UnionType or origin is typing.Union:
        shapes = [a for a in args if dataclasses.is_dataclass(a)]
        if len(shapes) > 1:  # one of several mappings: named by their classes
            kinds = " / ".join(a.__name__ for a in shapes)
            return f"mapping ({kinds})" + (" or null" if type(None) in args else "")
        return " or ".join("null" if a is type(None) else _type_name(a) for a in args)
    if origin is typing.Literal:
        return " / ".join(repr(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _nested(tp: Any) -> tuple[type | None, str]:
    """The dataclass a field holds (and the key suffix: "" or "[]" for a list of them)."""
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return tp, ""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is types.UnionType or origin is typing.Union:
        shapes = [a for a in args if dataclasses.is_dataclass(a) and isinstance(a, type)]
        if len(shapes) == 1:  # several: their keys are on the page that describes them
            return shapes[0], ""
    if origin is tuple and args and dataclasses.is_dataclass(args[0]):
        return args[0], "[]"
    return None, ""


def _default(f: dataclasses.Field[Any]) -> str:
    if f.default is not dataclasses.MISSING:
        value: Any = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return "required"
    if dataclasses.is_dataclass(value):
        return "(section)"
    if isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
        return f"({len(value)} entries)"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return "[" + ", ".join(_scalar(v) for v in value) + "]"
    return _scalar(value)


def _scalar(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)


def keys(cls: type, prefix: str = "") -> Iterator[Key]:
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if (cls, f.name) in SKIP or not f.init:
            continue
        path = prefix + f.name
        tp = hints[f.name]
        yield Key(path, _type_name(tp), _default(f), docs.get(f.name, ""), cls.__name__)
        inner, suffix = _nested(tp)
        if inner is not None:
            yield from keys(inner, path + suffix + ".")


def _cell(text: str) -> str:
    """Text for a table cell: `|` escaped, and `[` so that "[a, b] [m]" is no link."""
    return text.replace("|", "\\|").replace("[", "\\[")


def render() -> str:
    out: list[str] = []
    for title, root, module in FILES:
        out += [f"### {title}", "", f"Read into `{root.__name__}` ({module}).", ""]
        out += ["| key | type | default | what it does |", "|---|---|---|---|"]
        for k in keys(root):
            out.append(f"| `{k.path}` | {_cell(k.type)} | `{_cell(k.default)}` | {_cell(k.doc)} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def missing() -> list[Key]:
    return [k for _, root, _ in FILES for k in keys(root) if not k.doc]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.config_reference", description=__doc__)
    ap.add_argument("--print", action="store_true", help="print the reference, leave the page")
    ap.add_argument("--missing", action="store_true", help="list keys without a description")
    args = ap.parse_args(argv)
    if args.missing:
        for k in missing():
            print(f"{k.path}  ({k.owner})")
        return 1 if missing() else 0
    body = render()
    if args.print:
        print(body, end="")
        return 0
    write_section(PAGE, BEGIN, END, body.removesuffix("\n"))
    print(f"wrote the configuration reference to {PAGE}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
