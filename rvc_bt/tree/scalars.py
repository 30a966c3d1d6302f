"""Booleans are not numbers: the checks pydantic's lax mode skips for the fields and parameters of a tree.

pydantic (lax) reads `true` as 1.0 for a float and 1 as True for a bool, so `duration_s: true` or
`memory: 1` would load silently. `bool_number_problems` finds such values before pydantic sees them, by
reading the model's annotations (`float`, `int | None`, `tuple[float, float]`, `bool`, ...); everything
else (ranges, literals) stays pydantic's job. Text where only a number or a boolean fits (`"0.2"`, `"off"`) is
refused here too: lax pydantic would read it as 0.2 or false, where the file said text (`nan` from `--set`
is left to pydantic's range check, which names it).
"""

from __future__ import annotations

import math
import types
import typing
from typing import Any, Literal

from pydantic import BaseModel

from rvc_bt.tree.messages import join_path
from rvc_bt.tree.source import Loc, Problem, YList, YMap

_NUMBER = frozenset({int, float})


def _takes(annotation: Any) -> tuple[bool, bool, bool]:
    """(whether `annotation` takes a number, a boolean, text) for scalar annotations; anything that is not
    a number, a boolean or None (str, a path, a list, a model, ...) counts as taking text."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        takes = [_takes(arg) for arg in typing.get_args(annotation)]
        return any(t[0] for t in takes), any(t[1] for t in takes), any(t[2] for t in takes)
    if origin is Literal:
        args = typing.get_args(annotation)
        return (any(isinstance(a, int | float) and not isinstance(a, bool) for a in args),
                any(isinstance(a, bool) for a in args), any(isinstance(a, str) for a in args))
    if annotation is bool:
        return False, True, False
    if annotation is type(None):
        return False, False, False
    return annotation in _NUMBER, False, annotation not in _NUMBER


def _item_annotation(annotation: Any, index: int) -> Any:
    """The annotation of item `index` of a list/tuple annotation (None when it is not one, or unknown)."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            item = _item_annotation(arg, index)
            if item is not None:
                return item
        return None
    args = typing.get_args(annotation)
    if origin in (list, set, frozenset) and len(args) == 1:
        return args[0]
    if origin is tuple and args:
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
        return args[index] if index < len(args) else None
    return None


_LAX_BOOLS = frozenset({"0", "1", "off", "on", "f", "t", "false", "true", "n", "no", "y", "yes"})  # pydantic's


def _reads_as_number(text: str) -> bool:
    """Whether lax pydantic would read `text` as a finite number (`nan` from `--set` is left to its range
    check, which names it: "'nan' is not a number ...")."""
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _wrong(annotation: Any, value: Any) -> str | None:
    """Why `value` does not fit `annotation` as bool/number (None when it fits or is not our concern)."""
    if isinstance(value, YMap | dict):
        return None
    takes_number, takes_bool, takes_text = _takes(annotation)
    if isinstance(value, str) and not takes_text and ((_reads_as_number(value) and takes_number)
                                                      or (value.strip().lower() in _LAX_BOOLS and takes_bool)):
        # YAML keeps quotes: "off" or "0.2" is text, which pydantic's lax mode would read as false or 0.2.
        # (Text it would refuse anyway, `many` or `${hold}`, keeps pydantic's own message.)
        wanted = "a number" if takes_number and not takes_bool else "true or false" if takes_bool and not \
            takes_number else "a number or true/false"
        return f"expected {wanted}, got {value!r} (text: write it without quotes)"
    if isinstance(value, bool):
        if takes_number and not takes_bool:
            return f"expected a number, got {'true' if value else 'false'} (a boolean)"
        return None
    if isinstance(value, int | float) and takes_bool and not takes_number:
        return f"expected true or false, got {value!r} (a number)"
    return None


def _check(annotation: Any, value: Any, loc: Loc, path: str, note: str, out: list[Problem]) -> None:
    if isinstance(value, list):
        for i, item in enumerate(value):
            item_annotation = _item_annotation(annotation, i)
            if item_annotation is not None:
                item_loc = value.item_loc(i) if isinstance(value, YList) else loc
                _check(item_annotation, item, item_loc, f"{path}[{i}]", note, out)
        return
    why = _wrong(annotation, value)
    if why is not None:
        out.append(Problem(loc, path, why + note))


def bool_number_problems(model: type[BaseModel], where: YMap, path: str) -> tuple[list[Problem], set[str]]:
    """A boolean where `model` expects a number, or a number where it expects a boolean, in the mapping
    `where` (placed at their values, `(from --set ...)` when an override wrote them).

    Returns:
        The problems, and the names of the fields they are about (whose pydantic errors would repeat them).
    """
    problems: list[Problem] = []
    fields: set[str] = set()
    for name, info in model.model_fields.items():
        if name not in where:
            continue
        note = f" (from --set {where.notes[name]})" if name in where.notes else ""
        found: list[Problem] = []
        _check(info.annotation, where[name], where.value_loc(name), join_path(path, (name,)), note, found)
        if found:
            problems.extend(found)
            fields.add(name)
    return problems, fields
