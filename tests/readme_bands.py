"""Bands that are checked: a registered figure's band is read from its test's own assert.

`Band("<= 0.8", "m['pos_err_rms_m']", scale=1e3)` says: the holder test asserts
``m['pos_err_rms_m'] <= 0.8e-3`` (the subject compared with a number or a module-level
constant, in the test's function or in a function of the same file it calls, transitively),
and the figure is in millimetres (`scale` = figure unit per the test's unit). A subject that
is itself a literal constant the test uses (``TIMING_TARGETS['step_time_p50_ms']``, a target
the test compares its measurement with; ``figures['dobmpc'][0]``, the expected value of a
``pytest.approx``) gives its value as the bound on either side. The check reads
the assert with `ast` and fails when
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
from dataclasses import dataclass
from pathlib import Path

WIDTH_LIMIT = 2.0  # a band more than 2x wider than its figure needs a stated reason


@dataclass(frozen=True)
class Band:
    """`stated`: "<= X", "< X", ">= X", "> X", "A-B" or "= X" in the figure's unit; `subject`:
    the asserted expression as written in the test; `scale`: the figure's unit per the test's;
    `reason`: why a band wider than `WIDTH_LIMIT` x the figure is the right one."""

    stated: str
    subject: str
    scale: float = 1.0
    reason: str = ""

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


def _constants(tree: ast.Module) -> dict[str, float]:
    out: dict[str, float] = {}
    for node in tree.body:
        target = node.targets[0] if isinstance(node, ast.Assign) else getattr(node, "target", None)
        value = getattr(node, "value", None)
        if isinstance(target, ast.Name) and value is not None:
            try:
                v = ast.literal_eval(value)
            except ValueError:
                continue
            if isinstance(v, int | float) and not isinstance(v, bool):
                out[target.id] = float(v)
    return out


def _number(node: ast.expr, consts: dict[str, float]) -> float | None:
    """A number, a module-level constant, or the expected value of ``pytest.approx(X, ...)``."""
    if isinstance(node, ast.Name):
        return consts.get(node.id)
    if (
        isinstance(node, ast.Call)
        and ast.unparse(node.func) in ("pytest.approx", "approx")
        and node.args
    ):
        return _number(node.args[0], consts)
    try:
        v = ast.literal_eval(node)
    except ValueError:
        return None
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _functions(tree: ast.Module, name: str) -> list[ast.FunctionDef | ast.AsyncFunctionDef]:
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


def _constant_bound(
    tree: ast.Module, subject: str, fns: list[ast.FunctionDef | ast.AsyncFunctionDef]
) -> float | None:
    """`NAME`, `NAME['key']` or `NAME['key'][i]`: a literal constant (module-level, or assigned
    in the holder or a function it calls; a number, or a dict or tuple of them) that the holder
    uses; None when there is no such constant."""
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
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            return float(value) if ok and used else None
    return None


def asserted_bounds(
    repo: Path, holder: str, subject: str
) -> list[tuple[float | None, float | None]]:
    """Every (low, high) the holder's asserts put on `subject`, in the test's unit."""
    path, _, func = holder.partition("::")
    tree = parse_source((repo / path).read_text())
    consts = _constants(tree)
    want = _norm(subject)
    found: list[tuple[float | None, float | None]] = []
    fns = _functions(tree, func.split("[", 1)[0])
    if (value := _constant_bound(tree, subject, fns)) is not None:
        found.append((value, value))  # a constant the test compares with: either side's bound
    for fn in fns:
        compares = [
            part
            for node in ast.walk(fn)
            if isinstance(node, ast.Assert)
            for part in _conjuncts(node.test)
            if isinstance(part, ast.Compare)
        ]
        for cmp in compares:
            found += _tuple_equal(cmp, want)
            items = [cmp.left, *cmp.comparators]
            for i, op in enumerate(cmp.ops):
                left, right = items[i], items[i + 1]
                if ast.unparse(left) == want and (v := _number(right, consts)) is not None:
                    found.append(_from_op(op, v, subject_left=True))
                elif ast.unparse(right) == want and (v := _number(left, consts)) is not None:
                    found.append(_from_op(op, v, subject_left=False))
    return found


def _tuple_equal(cmp: ast.Compare, want: str) -> list[tuple[float | None, float | None]]:
    """``(a, b) == (1.0, 2.0)`` or ``x == (1.0, 2.0)`` (or lists): each element equals its
    number, ``x[0] == 1.0`` and ``x[1] == 2.0``."""
    if len(cmp.ops) != 1 or not isinstance(cmp.ops[0], ast.Eq):
        return []
    left, right = cmp.left, cmp.comparators[0]
    if not isinstance(right, ast.Tuple | ast.List):
        return []
    if isinstance(left, ast.Tuple | ast.List):
        subjects = [ast.unparse(a) for a in left.elts]
    else:  # `x == (30.0, 120.0)`: x[0] and x[1]
        subjects = [f"{ast.unparse(left)}[{i}]" for i in range(len(right.elts))]
    out: list[tuple[float | None, float | None]] = []
    for a, b in zip(subjects, right.elts, strict=False):
        if a == want and (v := _number(b, {})) is not None:
            out.append((v, v))
    return out


def _conjuncts(test: ast.expr) -> list[ast.expr]:
    """`a and b and c` -> [a, b, c]: each part of an assert's conjunction is asserted."""
    if isinstance(test, ast.BoolOp) and isinstance(test.op, ast.And):
        return [p for v in test.values for p in _conjuncts(v)]
    return [test]


def _from_op(op: ast.cmpop, v: float, subject_left: bool) -> tuple[float | None, float | None]:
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
        asserted = asserted_bounds(repo, holder, band.subject)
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
