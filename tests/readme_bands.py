"""Bands that are checked: a registered figure's band is read from its test's own assert.

`Band("<= 0.8", "m['pos_err_rms_m']", scale=1e3)` says: the holder test asserts
``m['pos_err_rms_m'] <= 0.8e-3`` (in the test's function or in a function of the same file it
calls, transitively), and the figure is in millimetres (`scale` = figure unit per the test's
unit). What is read, with `ast` (the subject is matched as `ast.unparse` writes it):
- a compare of the subject with a bound: a number, or a simple expression of numbers and
  named numbers (``2 * PERIOD_MS``; module-level constants and names the holder assigns once,
  ``stale_periods = 5``, ``amp, w = 0.2, 0.1``), chained (``0.042 <= x <= 0.056``), a part of
  an assert's ``and``, or the compare inside ``all(...)`` / ``any(...)`` of a generator;
- ``x >= max(a, b)`` (``x <= min(a, b)``): x bounded by a and by b;
- ``x >= 5 * y`` (numbers times expressions): the ratio ``x / y`` bounded by 5;
- ``x == pytest.approx(e, abs=t, rel=r)``: x equals e (a number, or element-wise a tuple:
  ``x[i]``; ``0.13 * y``: the ratio ``x / y``), ``abs(x - e)`` <= t, ``abs(x / e - 1)`` <= r;
- ``(a, b) == (1, 2)``, ``x == [1, 2]``, ``x == {"k": 1}``, ``a == b == 0.1``: each equality;
- a subject that is a literal constant the test uses (``TIMING_TARGETS['step_time_p50_ms']``,
  a target it compares its measurement with; a pair ``(low, high)`` is a band), or an
  expression of the test's named numbers (``amp * w``): its value, the bound on either side;
- a subject ``name=``: the number a call in the test passes as that keyword argument (a
  setting of the flight: ``LinkModel(delay_s=0.05)``);
- with ``either=True``, the two sides of an assert's ``or`` too: for a figure that is one of
  the ``or``'s thresholds (a side of an ``or`` holds no measured figure on its own).
A divisor of a ratio is taken as positive (an RMS, a period, a speed bound). The check fails
when
- no assert of the holder compares that subject with a number (the bound moved or went);
- the band stated in the registry is not the test's bound (edit one, the other must follow);
- the figure is outside its band;
- the band is more than twice as wide as the figure (an upper bound above 2x the figure, a
  lower bound below half of it) and the registry gives no `reason`.
"""

from __future__ import annotations

import ast
import functools
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeAlias

WIDTH_LIMIT = 2.0  # a band more than 2x wider than its figure needs a stated reason


@dataclass(frozen=True)
class Band:
    """`stated`: "<= X", "< X", ">= X", "> X", "A-B" or "= X" in the figure's unit; `subject`:
    the asserted expression as written in the test; `scale`: the figure's unit per the test's;
    `reason`: why a band wider than `WIDTH_LIMIT` x the figure is the right one; `either`: the
    figure is a threshold of one side of the test's ``or`` (read there too)."""

    stated: str
    subject: str
    scale: float = 1.0
    reason: str = ""
    either: bool = False

    def limits(self) -> tuple[float | None, float | None]:
        s = self.stated.strip()
        if m := re.fullmatch(r"(<=|<|>=|>|=)\s*(-?[\d.e+-]+)", s):
            v = float(m.group(2))
            op = m.group(1)
            return {"<=": (None, v), "<": (None, v), ">=": (v, None), ">": (v, None)}.get(
                op, (v, v)
            )
        if m := re.fullmatch(r"(-?[\d.e+]+)\s*-\s*(-?[\d.e+]+)", s):
            return float(m.group(1)), float(m.group(2))
        raise ValueError(f"band not understood: {self.stated!r}")


@functools.lru_cache(maxsize=64)
def parse_source(source: str) -> ast.Module:
    """A test file's tree (cached by its text: the registry names the same files often)."""
    return ast.parse(source)


def _norm(expr: str) -> str:
    return ast.unparse(ast.parse(expr, mode="eval").body)


FunctionNode: TypeAlias = ast.FunctionDef | ast.AsyncFunctionDef
Bound: TypeAlias = tuple[float | None, float | None]

_BINOPS: dict[type[ast.operator], Callable[[float, float], float]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}
_FUNCS: dict[str, Callable[[float], float]] = {
    "math.radians": math.radians,
    "math.degrees": math.degrees,
    "np.radians": math.radians,
    "np.degrees": math.degrees,
    "float": float,
    "int": float,
}
_NAMED = {"math.pi": math.pi, "np.pi": math.pi}
_APPROX = ("pytest.approx", "approx")


def _constants(tree: ast.Module, fns: Sequence[FunctionNode] = ()) -> dict[str, float]:
    """Named numbers: module-level assignments (a number, or a simple expression of numbers and
    of names assigned before it, e.g. ``LIMIT_MS = 2 * PERIOD_MS``; ``A, B = 1.0, 2.0`` too),
    and the names the holder or a function it calls assigns once to such an expression (a name
    assigned twice is dropped)."""
    out: dict[str, float] = {}
    for node in tree.body:
        for name, expr in _assigned(node):
            if (v := _number(expr, out)) is not None:
                out[name] = v
    local: dict[str, list[float | None]] = {}
    for fn in fns:
        for st in ast.walk(fn):
            for name, expr in _assigned(st):
                local.setdefault(name, []).append(_number(expr, out))
    for key, values in local.items():
        if key not in out and len(values) == 1 and values[0] is not None:
            out[key] = values[0]
    return out


def _assigned(node: ast.AST) -> list[tuple[str, ast.expr]]:
    """(name, value) of ``x = e`` and ``x: T = e``, and of each name of ``a, b = 1, 2``."""
    if isinstance(node, ast.Assign) and len(node.targets) == 1:
        target, value = node.targets[0], node.value
    elif isinstance(node, ast.AnnAssign) and node.value is not None:
        target, value = node.target, node.value
    else:
        return []
    if isinstance(target, ast.Tuple) and isinstance(value, ast.Tuple):
        pairs = list(zip(target.elts, value.elts, strict=False))
    else:
        pairs = [(target, value)]
    return [(t.id, v) for t, v in pairs if isinstance(t, ast.Name)]


def _is_approx(node: ast.expr) -> bool:
    return isinstance(node, ast.Call) and ast.unparse(node.func) in _APPROX and bool(node.args)


def _number(node: ast.expr, consts: Mapping[str, float]) -> float | None:
    """A number; a named constant; the expected value of ``pytest.approx(X, ...)``; or a simple
    expression of them (``+ - * / **``, a sign, ``math.pi``, ``math.radians(X)``...)."""
    if isinstance(node, ast.Name):
        return consts.get(node.id)
    if isinstance(node, ast.Attribute):
        return _NAMED.get(ast.unparse(node))
    if _is_approx(node):
        assert isinstance(node, ast.Call)
        return _number(node.args[0], consts)
    if isinstance(node, ast.Call):
        func = _FUNCS.get(ast.unparse(node.func))
        if func is None or len(node.args) != 1 or node.keywords:
            return None
        v = _number(node.args[0], consts)
        return None if v is None else float(func(v))
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        a, b = _number(node.left, consts), _number(node.right, consts)
        if a is None or b is None or (isinstance(node.op, ast.Div) and b == 0):
            return None
        return float(_BINOPS[type(node.op)](a, b))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        v = _number(node.operand, consts)
        return None if v is None else (-v if isinstance(node.op, ast.USub) else v)
    try:
        v = ast.literal_eval(node)
    except ValueError:
        return None
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _functions(tree: ast.Module, name: str) -> list[FunctionNode]:
    """The holder function and the functions of the same file it calls, transitively."""
    defs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}
    if name not in defs:
        return []
    seen, todo = [name], [name]
    while todo:
        for c in ast.walk(defs[todo.pop()]):
            if isinstance(c, ast.Call) and isinstance(c.func, ast.Name):
                if c.func.id in defs and c.func.id not in seen:
                    seen.append(c.func.id)
                    todo.append(c.func.id)
    return [defs[n] for n in seen]


def _constant_bound(tree: ast.Module, subject: str, fns: list[FunctionNode]) -> Bound | None:
    """`NAME`, `NAME['key']` or `NAME['key'][i]`: a literal constant (module-level, or assigned
    in the holder or a function it calls; a number, or a dict or tuple of them) that the holder
    uses. A number is the bound on either side, a pair ``(low, high)`` a band; None when there
    is no such constant."""
    node = ast.parse(subject, mode="eval").body
    keys: list[object] = []
    while isinstance(node, ast.Subscript):
        try:
            keys.insert(0, ast.literal_eval(node.slice))
        except ValueError:
            return None
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    name = node.id
    used = any(isinstance(n, ast.Name) and n.id == name for f in fns for n in ast.walk(f))
    local = [st for f in fns for st in ast.walk(f) if isinstance(st, ast.Assign)]
    for st in [*tree.body, *local]:
        if isinstance(st, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == name for t in st.targets
        ):
            try:
                value = ast.literal_eval(st.value)
            except ValueError:
                return None
            for key in keys:
                try:
                    value = value[key]
                except (KeyError, IndexError, TypeError):
                    return None
            if not used:
                return None
            if _is_real(value):
                return float(value), float(value)
            pair = isinstance(value, tuple | list) and len(value) == 2
            if pair and all(_is_real(v) for v in value):
                return float(value[0]), float(value[1])
            return None
    return None


def _is_real(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _settings(fns: list[FunctionNode], subject: str, consts: Mapping[str, float]) -> list[Bound]:
    """`name=`: the number a call of the holder (or of a function it calls) passes as the
    keyword argument `name` (a setting of the flight, e.g. ``fly(delay_s=0.05)``)."""
    key = subject.strip().removesuffix("=")
    out: list[Bound] = []
    for fn in fns:
        for call in ast.walk(fn):
            for kw in call.keywords if isinstance(call, ast.Call) else []:
                if kw.arg == key and (v := _number(kw.value, consts)) is not None:
                    out.append((v, v))
    return out


def asserted_bounds(repo: Path, holder: str, subject: str, either: bool = False) -> list[Bound]:
    """Every (low, high) the holder's asserts put on `subject`, in the test's unit; with
    `either`, also the bounds of each side of an assert's `or` (a figure that is one of the
    `or`'s thresholds, not a figure the `or` holds)."""
    path, _, func = holder.partition("::")
    tree, fns, consts, facts = _holder((repo / path).read_text(), func.split("[", 1)[0], either)
    if subject.strip().endswith("="):
        return _settings(list(fns), subject, consts)
    want = _norm(subject)
    found: list[Bound] = []
    if (value := _constant_bound(tree, subject, list(fns))) is not None:
        found.append(value)  # a constant the test compares with: either side's bound
    elif _uses_names(ast.parse(subject, mode="eval").body, consts) and (
        (v := _number(ast.parse(subject, mode="eval").body, consts)) is not None
    ):
        found.append((v, v))  # a setting of the test: an expression of its named numbers
    return found + [bound for text, bound in facts if text == want]


@functools.lru_cache(maxsize=256)
def _holder(
    source: str, func: str, either: bool
) -> tuple[
    ast.Module, tuple[FunctionNode, ...], Mapping[str, float], tuple[tuple[str, Bound], ...]
]:
    """A holder's tree, functions, named numbers and every (subject, bound) its asserts give
    (cached by the file's text: the registry names the same tests often)."""
    tree = parse_source(source)
    fns = _functions(tree, func)
    consts = _constants(tree, fns)
    facts = tuple(f for fn in fns for cmp in _compares(fn, either) for f in _facts(cmp, consts))
    return tree, tuple(fns), consts, facts


def _uses_names(node: ast.expr, consts: Mapping[str, float]) -> bool:
    """Whether the expression names one of the test's constants (a bare number bounds nothing)."""
    return any(isinstance(n, ast.Name) and n.id in consts for n in ast.walk(node))


def _compares(fn: FunctionNode, either: bool = False) -> list[ast.Compare]:
    """The comparisons the function asserts: each part of an assert's `and` (with `either`,
    of its `or` too), and the compare inside ``all(...)`` or ``any(...)`` of a generator (for
    all elements, or for the best)."""
    out: list[ast.Compare] = []
    todo = [node.test for node in ast.walk(fn) if isinstance(node, ast.Assert)]
    while todo:
        part = todo.pop(0)
        if isinstance(part, ast.BoolOp) and (either or isinstance(part.op, ast.And)):
            todo[:0] = part.values
        elif isinstance(part, ast.Compare):
            out.append(part)
        elif (
            isinstance(part, ast.Call)
            and ast.unparse(part.func) in ("all", "any")
            and len(part.args) == 1
            and isinstance(part.args[0], ast.GeneratorExp)
        ):
            todo.append(part.args[0].elt)
    return out


def _facts(cmp: ast.Compare, consts: Mapping[str, float]) -> list[tuple[str, Bound]]:
    """(subject, bound) for each link of a (chained) compare (see `_link`), and each item of a
    chain of equalities with one number."""
    out = _tuple_equal(cmp, consts)
    items = [cmp.left, *cmp.comparators]
    for i, op in enumerate(cmp.ops):
        out += _link(items[i], op, items[i + 1], consts)
    # `a == b == 0.1`: each item of a chain of equalities equals its number
    values = [v for e in items if (v := _number(e, consts)) is not None]
    if len(items) > 2 and all(isinstance(op, ast.Eq) for op in cmp.ops) and len(values) == 1:
        out += [(ast.unparse(e), (values[0], values[0])) for e in items]
    return out


def _link(
    left: ast.expr, op: ast.cmpop, right: ast.expr, consts: Mapping[str, float]
) -> list[tuple[str, Bound]]:
    """What ``left op right`` bounds:
    - ``x <= 0.8e-3`` (or ``0.8e-3 >= x``): x, by a number or a simple expression of numbers
      and named constants;
    - ``x >= max(a, b)`` / ``x <= min(a, b)``: x by each of a and b;
    - ``x >= 5 * y`` (numbers times expressions, ``1e-5 * y * z``): the ratio ``x / y`` (``x
      / (y * z)``), by 5 (the divisor taken as positive: an RMS, a period, a speed bound);
    - ``x == pytest.approx(y, abs=t)``: ``abs(x - y)`` within t; ``rel=t``: ``abs(x / y - 1)``
      within t; ``x == pytest.approx((a, b))``: ``x[0]`` and ``x[1]``; ``x ==
      pytest.approx(0.13 * y)``: ``x / y`` equals 0.13."""
    if isinstance(op, ast.Eq) and isinstance(right, ast.Call) and _is_approx(right):
        return _approx(left, right, consts)
    if (v := _number(right, consts)) is not None:
        return [(ast.unparse(left), _from_op(op, v, subject_left=True))]
    if (v := _number(left, consts)) is not None:
        return [(ast.unparse(right), _from_op(op, v, subject_left=False))]
    below = isinstance(op, ast.Lt | ast.LtE)  # left below right
    if isinstance(right, ast.Call) and _extreme(right) == ("min" if below else "max"):
        return [f for arg in right.args for f in _link(left, op, arg, consts)]
    if isinstance(left, ast.Call) and _extreme(left) == ("max" if below else "min"):
        return [f for arg in left.args for f in _link(arg, op, right, consts)]
    out: list[tuple[str, Bound]] = []
    for a, b, subject_left in ((left, right, True), (right, left, False)):
        if isinstance(b, ast.BinOp) and isinstance(b.op, ast.Mult):
            factors = _factors(b)
            numbers = [v for f in factors if (v := _number(f, consts)) is not None]
            others = [f for f in factors if _number(f, consts) is None]
            if numbers and others:
                rest = functools.reduce(lambda x, y: ast.BinOp(x, ast.Mult(), y), others)
                ratio = ast.BinOp(a, ast.Div(), rest)
                out.append((ast.unparse(ratio), _from_op(op, math.prod(numbers), subject_left)))
    return out


def _factors(node: ast.expr) -> list[ast.expr]:
    """``a * 2 * b`` -> [a, 2, b]."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
        return [*_factors(node.left), *_factors(node.right)]
    return [node]


def _extreme(call: ast.Call) -> str:
    """`min` or `max` for a call of either without keywords, else an empty string."""
    name = ast.unparse(call.func)
    return name if name in ("min", "max") and not call.keywords else ""


def _approx(
    left: ast.expr, right: ast.Call, consts: Mapping[str, float]
) -> list[tuple[str, Bound]]:
    """``x == pytest.approx(e, abs=t, rel=r)``: x equals e (a number, or each element of a
    tuple of numbers: ``x[i]``), ``abs(x - e)`` is at most t and ``abs(x / e - 1)`` at most r."""
    expected = right.args[0]
    out: list[tuple[str, Bound]] = []
    if (v := _number(expected, consts)) is not None:
        out.append((ast.unparse(left), (v, v)))
    elif isinstance(expected, ast.Tuple | ast.List):
        for i, e in enumerate(expected.elts):
            if (v := _number(e, consts)) is not None:
                out.append((f"{ast.unparse(left)}[{i}]", (v, v)))
    else:  # `x == pytest.approx(0.13 * y)`: the ratio x / y
        out += _link(left, ast.Eq(), expected, consts)
    for kw in right.keywords:
        if kw.arg not in ("abs", "rel") or (t := _number(kw.value, consts)) is None:
            continue
        if kw.arg == "abs":
            off: ast.expr = ast.BinOp(left, ast.Sub(), expected)
        else:
            off = ast.BinOp(ast.BinOp(left, ast.Div(), expected), ast.Sub(), ast.Constant(1))
        out.append((ast.unparse(ast.Call(ast.Name("abs"), [off], [])), (None, t)))
    return out


def _tuple_equal(cmp: ast.Compare, consts: Mapping[str, float]) -> list[tuple[str, Bound]]:
    """``(a, b) == (1.0, 2.0)`` or ``x == (1.0, 2.0)`` (or lists): each element equals its
    number, ``x[0] == 1.0`` and ``x[1] == 2.0``; ``x == {"a": 1.0}``: ``x['a'] == 1.0``."""
    if len(cmp.ops) != 1 or not isinstance(cmp.ops[0], ast.Eq):
        return []
    left, right = cmp.left, cmp.comparators[0]
    if isinstance(right, ast.Dict):
        return _dict_equal(ast.unparse(left), right, consts)
    if not isinstance(right, ast.Tuple | ast.List):
        return []
    if isinstance(left, ast.Tuple | ast.List):
        subjects = [ast.unparse(a) for a in left.elts]
    else:  # `x == (30.0, 120.0)`: x[0] and x[1]
        subjects = [f"{ast.unparse(left)}[{i}]" for i in range(len(right.elts))]
    return [
        (a, (v, v))
        for a, b in zip(subjects, right.elts, strict=False)
        if (v := _number(b, consts)) is not None
    ]


def _dict_equal(left: str, right: ast.Dict, consts: Mapping[str, float]) -> list[tuple[str, Bound]]:
    """``x == {"a": {"b": 1000}}``: ``x['a']['b']`` equals 1000 (literal keys, nested)."""
    out: list[tuple[str, Bound]] = []
    for key, value in zip(right.keys, right.values, strict=True):
        if not isinstance(key, ast.Constant):
            continue
        subject = f"{left}[{key.value!r}]"
        if isinstance(value, ast.Dict):
            out += _dict_equal(subject, value, consts)
        elif (v := _number(value, consts)) is not None:
            out.append((_norm(subject), (v, v)))
    return out


def _from_op(op: ast.cmpop, v: float, subject_left: bool) -> Bound:
    if isinstance(op, ast.Eq):
        return v, v
    upper = isinstance(op, ast.Lt | ast.LtE) == subject_left
    return (None, v) if upper else (v, None)


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-15)


def band_problems(
    text: str, holder: str, bands: tuple[Band | str | None, ...], figures: list[str], repo: Path
) -> list[str]:
    """What is wrong with the bands of one registered text (empty: each band is its test's)."""
    where = f"band of {text!r}"
    if len(bands) != len(figures):
        return [f"{where}: {len(bands)} bands for {len(figures)} braced figures"]
    out: list[str] = []
    for band, figure in zip(bands, figures, strict=True):
        if not isinstance(band, Band):  # None: not a measured figure; a string: in words
            continue
        lo, hi = band.limits()
        asserted = asserted_bounds(repo, holder, band.subject, band.either)
        # A two-sided band may come from one chained compare or from two asserts.
        los = {b[0] for b in asserted if b[0] is not None}
        his = {b[1] for b in asserted if b[1] is not None}
        scaled_lo = {x * band.scale for x in los}
        scaled_hi = {x * band.scale for x in his}
        ok_lo = lo is None or any(_close(lo, x) for x in scaled_lo)
        ok_hi = hi is None or any(_close(hi, x) for x in scaled_hi)
        if not asserted:
            out.append(f"{where}: {holder} asserts nothing on {band.subject!r}")
            continue
        if not (ok_lo and ok_hi):
            bounds = sorted(f"{x:g}" for x in scaled_lo | scaled_hi)
            out.append(
                f"{where}: stated {band.stated!r} is not the bound {holder} asserts on"
                f" {band.subject!r} (x {band.scale:g}: {', '.join(bounds)})"
            )
            continue
        value = float(figure.replace(",", ""))
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            out.append(f"{where}: figure {figure} is outside its band {band.stated!r}")
            continue
        wide = (hi is not None and hi > WIDTH_LIMIT * abs(value)) or (
            lo is not None and lo < abs(value) / WIDTH_LIMIT
        )
        if wide and not band.reason:
            out.append(
                f"{where}: band {band.stated!r} is more than {WIDTH_LIMIT:g}x wider than"
                f" {figure} and no reason is given"
            )
    return out
