"""pydantic validation errors translated into tree-file problems: location, node path, our wording.

`12.0 is above the limit 2.0`, `unknown parameter 'sped_mm_s'; did you mean 'speed_mm_s'?`,
`missing required parameter 'duration_s' (FAILURE if the child still runs after this long)`.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ValidationError

from rvc_bt.errors import short_repr
from rvc_bt.tree.registry import closest, did_you_mean
from rvc_bt.tree.source import Problem, Unresolved, YMap


def join_path(base: str, parts: tuple[Any, ...]) -> str:
    """`root.child` + ("params", "x", 0) → `root.child.params.x[0]`."""
    out = base
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else f".{part}"
    return out


#: pydantic's bound checks → (the bound's ctx key, how a NaN message states the expectation).
_BOUNDS = {"less_than_equal": ("le", "at most"), "greater_than_equal": ("ge", "at least"),
           "less_than": ("lt", "below"), "greater_than": ("gt", "above")}


def _is_nan(value: Any) -> bool:
    """Whether `value` (as written, or as pydantic would read it) is NaN, which fails every bound check."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        return False
    try:
        return math.isnan(float(value))
    except ValueError:
        return False


_OUTSIDE = {"less_than_equal": "is above the limit", "greater_than_equal": "is below the limit",
            "less_than": "must be below", "greater_than": "must be above"}


def bound_phrase(err: Any) -> str | None:
    """What a value that failed one of pydantic's bound checks is, after the value itself: `is above the
    limit 3.0`, or `is not a number (expected at most 3.0)` for a NaN; None for any other kind of error."""
    kind = err["type"]
    if kind not in _BOUNDS:
        return None
    key, expectation = _BOUNDS[kind]
    limit = (err.get("ctx") or {}).get(key)
    if _is_nan(err.get("input")):
        # NaN compares false with everything, so "nan is above the limit" would be wrong and misleading.
        return f"is not a number (expected {expectation} {limit})"
    return f"{_OUTSIDE[kind]} {limit}"


def _message(err: Any, model: type[BaseModel], what: str) -> str:
    kind = err["type"]
    field = str(err["loc"][0]) if err["loc"] else ""
    ctx = err.get("ctx") or {}
    value = err.get("input")
    if kind == "missing":
        info = model.model_fields.get(field)
        desc = f" ({info.description})" if info is not None and info.description else ""
        return f"missing required {what} {field!r}{desc}"
    if kind == "extra_forbidden":
        known = list(model.model_fields)
        listing = f" (known: {', '.join(known)})" if known else f" (this node takes no {what}s)"
        return f"unknown {what} {field!r}{did_you_mean(field, known)}{listing}"
    bound = bound_phrase(err)
    if bound is not None:
        return f"{short_repr(value)} {bound}"
    if kind == "value_error" and "error" in ctx:
        # Our own validators word the rule to read after the value: "0 is not a repeat count: ...".
        return f"{short_repr(value)} {ctx['error']}"
    if kind == "literal_error":
        expected = str(ctx.get("expected", ""))
        options = [part.strip().strip("'") for part in expected.replace(" or ", ",").split(",") if part.strip()]
        near = closest(value, options, n=1) if isinstance(value, str) else []
        hint = f"; did you mean {near[0]!r}?" if near else ""
        return f"{short_repr(value)} is not one of {expected}{hint}"
    msg = str(err.get("msg", kind))
    return f"{short_repr(value)}: {msg[:1].lower()}{msg[1:]}"


def translate(exc: ValidationError, where: YMap, path: str, model: type[BaseModel], what: str,
              skip: frozenset[str] | set[str] = frozenset()) -> list[Problem]:
    """One Problem per pydantic error, placed at the offending key/value of `where` (a located mapping).

    Errors about a field in `skip` (already reported another way) and about text with an undefined
    `${...}` (reported where the substitution failed) are left out: one root cause, one message.
    """
    problems = []
    for err in exc.errors():
        loc_parts = tuple(err["loc"])
        field = str(loc_parts[0]) if loc_parts else ""
        if field in skip or isinstance(err.get("input"), Unresolved):
            continue
        if err["type"] == "extra_forbidden":
            loc = where.key_loc(field)
        elif field in where:
            loc = where.value_loc(field)
        else:
            loc = where.loc
        message = _message(err, model, what)
        if field in where.notes:
            message += f" (from --set {where.notes[field]})"
        problems.append(Problem(loc, join_path(path, loc_parts), message))
    return problems
