"""`--set NODE.PARAM=VALUE`: command-line overrides of a node's parameter or field, applied before validation.

NODE is a node's unique name, in the tree or in its abort policy (they share one name space:
`abort_retract.speed_mm_s=0.2`); PARAM a parameter of a skill/condition (written into its `params:`,
`lower.speed_mm_s=0.05`) or a field of a composite/decorator (`approach_with_retry.num_failures=5`).
VALUE is parsed as YAML (`30`, `0.5`, `true`, `fast`). An unknown NODE or PARAM is a problem naming the
nearest valid ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rvc_bt.tree.registry import Registry, did_you_mean
from rvc_bt.tree.source import Loc, Problem, YMap, parse_scalar
from rvc_bt.tree.spec import KINDS
from rvc_bt.tree.validate import iter_nodes, kind_keys, node_name


@dataclass(frozen=True)
class Override:
    """One parsed `--set` argument."""

    text: str
    node: str
    param: str
    value: Any


def parse_override(text: str) -> Override | None:
    """`NODE.PARAM=VALUE` → Override, or None when the shape is wrong."""
    target, sep, value = text.partition("=")
    node, dot, param = target.strip().rpartition(".")
    if not sep or not dot or not node or not param:
        return None
    return Override(text, node, param, parse_scalar(value.strip()))


def _param_names(raw: YMap, registry: Registry) -> tuple[list[str], bool] | None:
    """(settable names, whether they are plug-in params) for a node; None when its type is unknown."""
    kind = KINDS[kind_keys(raw)[0]]
    if kind.family == "leaf":
        type_name = raw[kind.key]
        if not isinstance(type_name, str) or not registry.has(kind.key, type_name):
            return None
        return list(registry.get(kind.key, type_name).Params.model_fields), True
    assert kind.fields is not None
    return list(kind.fields.model_fields), False


def apply_overrides(tops: Sequence[YMap], overrides: Sequence[str], registry: Registry,
                    file_loc: Loc) -> list[Problem]:
    """Write each override into the located trees under `tops` (the root, then the abort policy: one name
    space); return the problems (unknown node/param)."""
    problems: list[Problem] = []
    by_name: dict[str, YMap] = {}
    for top in tops:
        for raw in iter_nodes(top):
            name = node_name(raw)
            if name is not None:
                by_name.setdefault(name, raw)
    for text in overrides:
        item = parse_override(text)
        if item is None:
            problems.append(Problem(file_loc, "--set", f"{text!r}: expected NODE.PARAM=VALUE, "
                                                       "e.g. lower.speed_mm_s=0.05"))
            continue
        found = by_name.get(item.node)
        if found is None:
            hint = did_you_mean(item.node, list(by_name)) or f" (nodes: {', '.join(sorted(by_name))})"
            problems.append(Problem(file_loc, "--set", f"{text!r}: no node named {item.node!r}{hint}"))
            continue
        raw = found
        names = _param_names(raw, registry)
        loc = raw.loc
        if names is None:
            continue  # the node's unknown type is reported by validation
        allowed, is_params = names
        if item.param not in allowed:
            what = "parameter" if is_params else "field"
            listing = ", ".join(allowed) or "none"
            problems.append(Problem(loc, "--set", f"{text!r}: node {item.node!r} has no {what} {item.param!r}"
                                                  f"{did_you_mean(item.param, allowed)} (settable: {listing})"))
            continue
        target: YMap = raw
        if is_params:
            params = raw.get("params")
            if params is None:
                params = YMap(loc)
                raw.set("params", params, loc)
            elif not isinstance(params, YMap):
                continue  # the malformed `params:` is reported by validation; an override does not repair it
            target = params
        target.set(item.param, item.value, target.value_loc(item.param) if item.param in target else loc)
        target.notes[item.param] = text
    return problems
