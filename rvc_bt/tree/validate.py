"""Structure, per-node schema and semantic checks of an include-expanded tree → `NodeSpec`s and problems.

Stages: the file's syntax and top level were checked by `include.load_document`; here each node must
have exactly one known kind key and only the keys that kind takes (structure), composite/decorator
fields and plug-in params must satisfy their pydantic models (schema), and names must be unique, guard
`while` entries must be conditions, `selected` must name children (semantics). Every problem is kept.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from pydantic import BaseModel, ValidationError

from rvc_bt.errors import UsageError
from rvc_bt.tree.messages import translate
from rvc_bt.tree.registry import Registry, did_you_mean
from rvc_bt.tree.source import Loc, Problem, YList, YMap
from rvc_bt.tree.spec import KINDS, LEAF_KEYS, Kind, NodeSpec, ParallelFields, snake_case

_KIND_LIST = ", ".join(KINDS)


def kind_keys(raw: YMap) -> list[str]:
    """The kind keys present in a node mapping (exactly one in a valid node)."""
    return [key for key in raw if key in KINDS]


def node_name(raw: YMap) -> str | None:
    """The node's unique name as the tree will know it (None if it cannot be determined)."""
    keys = kind_keys(raw)
    if len(keys) != 1:
        return None
    kind = KINDS[keys[0]]
    value = raw[keys[0]]
    if kind.family == "leaf":
        name = raw.get("name", snake_case(value) if isinstance(value, str) else None)
        return name if isinstance(name, str) and name else None
    return value if isinstance(value, str) and value else None


def iter_nodes(raw: Any) -> Iterator[YMap]:
    """Every node mapping at a node position below and at `raw` (children, child, while)."""
    if not isinstance(raw, YMap):
        return
    yield raw
    for key in ("while", "children"):
        items = raw.get(key)
        if isinstance(items, YList):
            for item in items:
                yield from iter_nodes(item)
    yield from iter_nodes(raw.get("child"))


class Validator:
    """Walks located nodes, building `NodeSpec`s and appending `Problem`s."""

    def __init__(self, registry: Registry, problems: list[Problem]) -> None:
        self.registry = registry
        self.problems = problems
        self._origin = ""  # the include file of the node being validated ("" for the top file)

    def add(self, loc: Loc, path: str, message: str) -> None:
        self.problems.append(Problem(loc, path, message))

    def tree(self, root: YMap, path: str = "root") -> NodeSpec | None:
        """Validate the whole tree under `root`; semantic checks included."""
        spec = self.node(root, path, root.loc)
        if spec is not None:
            self._unique_names(spec)
        return spec

    def node(self, raw: Any, path: str, loc: Loc) -> NodeSpec | None:
        """Validate one node and (recursively) what is below it."""
        if raw is None:
            return None  # an include that failed, already reported
        if not isinstance(raw, YMap):
            self.add(loc, path, f"expected a node mapping with one kind key ({_KIND_LIST}), got {raw!r}")
            return None
        outer = self._origin
        if raw.origin:
            path = f"{path}<{raw.origin}>"
            self._origin = raw.origin
        try:
            return self._node(raw, path)
        finally:
            self._origin = outer

    def _node(self, raw: YMap, path: str) -> NodeSpec | None:
        keys = kind_keys(raw)
        if not keys:
            self._no_kind(raw, path)
            return None
        if len(keys) > 1:
            self.add(raw.key_loc(keys[1]), path,
                     f"a node has exactly one kind key, got {' and '.join(repr(k) for k in keys)}")
            return None
        kind = KINDS[keys[0]]
        self._unknown_keys(raw, kind, path)
        if kind.family == "leaf":
            return self._leaf(raw, kind, path)
        name = raw[kind.key]
        if not isinstance(name, str) or not name:
            self.add(raw.value_loc(kind.key), f"{path}.{kind.key}",
                     f"expected the node name after '{kind.key}:', got {name!r}")
            name = f"<{kind.key} at {raw.loc.line}:{raw.loc.col}>"
        spec = NodeSpec(kind=kind.key, name=name, loc=raw.key_loc(kind.key), path=path,
                        included_from=self._origin)
        spec.fields = self._fields(raw, kind, path)
        if "children" in kind.structural:
            spec.children = self._children(raw, kind, path)
            self._parallel_selected(raw, spec, path)
        if "while" in kind.structural:
            spec.conditions = self._conditions(raw, kind, path)
        if "child" in kind.structural:
            child = self._one_child(raw, kind, path)
            spec.children = [child] if child is not None else []
        return spec

    # --- structure -----------------------------------------------------------------------------------

    def _no_kind(self, raw: YMap, path: str) -> None:
        unknown = [key for key in raw if key not in ("name", "params", "children", "child", "while")]
        if unknown:
            key = unknown[0]
            hint = did_you_mean(key, list(KINDS)) or f" (kinds: {_KIND_LIST})"
            self.add(raw.key_loc(key), path, f"unknown node kind {key!r}{hint}")
        else:
            self.add(raw.loc, path, f"a node needs one kind key ({_KIND_LIST}), got keys {', '.join(raw) or 'none'}")

    def _allowed(self, kind: Kind) -> list[str]:
        if kind.family == "leaf":
            return [kind.key, *LEAF_KEYS]
        fields = list(kind.fields.model_fields) if kind.fields is not None else []
        return [kind.key, *kind.structural, *fields]

    def _unknown_keys(self, raw: YMap, kind: Kind, path: str) -> None:
        allowed = self._allowed(kind)
        for key in raw:
            if key in allowed:
                continue
            if key in KINDS:
                continue  # reported as a second kind key
            hint = did_you_mean(key, allowed)
            if not hint and key == "name" and kind.family != "leaf":
                hint = f" (a {kind.key}'s name is the value of '{kind.key}:')"
            self.add(raw.key_loc(key), f"{path}.{key}",
                     f"unknown key {key!r} for {kind.key}{hint} (allowed: {', '.join(allowed)})")

    def _children(self, raw: YMap, kind: Kind, path: str) -> list[NodeSpec]:
        items = raw.get("children")
        if items is None:
            self.add(raw.key_loc(kind.key), path, f"{kind.key} needs 'children': a list of at least one node")
            return []
        if not isinstance(items, YList):
            self.add(raw.value_loc("children"), f"{path}.children",
                     f"expected a list of nodes, got {items!r}")
            return []
        if not items:
            self.add(raw.value_loc("children"), f"{path}.children",
                     f"{kind.key} needs at least one child, got an empty list")
        out = []
        for i, item in enumerate(items):
            spec = self.node(item, f"{path}.children[{i}]", items.item_loc(i))
            if spec is not None:
                out.append(spec)
        return out

    def _one_child(self, raw: YMap, kind: Kind, path: str) -> NodeSpec | None:
        if "child" not in raw:
            hint = " (use 'child:', not 'children:')" if "children" in raw else ""
            self.add(raw.key_loc(kind.key), path, f"{kind.key} needs exactly one 'child' node, got none{hint}")
            return None
        child = raw["child"]
        if isinstance(child, YList):
            self.add(raw.value_loc("child"), f"{path}.child",
                     f"{kind.key} needs exactly one child (a node mapping), got a list of {len(child)}")
            return None
        return self.node(child, f"{path}.child", raw.value_loc("child"))

    def _conditions(self, raw: YMap, kind: Kind, path: str) -> list[NodeSpec]:
        items = raw.get("while")
        if not isinstance(items, YList) or not items:
            loc = raw.value_loc("while") if "while" in raw else raw.key_loc(kind.key)
            self.add(loc, f"{path}.while", f"{kind.key} needs 'while': a non-empty list of condition nodes, "
                                           f"got {items!r}")
            return []
        out = []
        for i, item in enumerate(items):
            sub = f"{path}.while[{i}]"
            spec = self.node(item, sub, items.item_loc(i))
            if spec is None:
                continue
            if spec.kind != "condition":
                self.add(spec.loc, sub, f"a {kind.key}'s 'while' entries must be conditions, got a {spec.kind}")
                continue
            out.append(spec)
        return out

    # --- schema --------------------------------------------------------------------------------------

    def _fields(self, raw: YMap, kind: Kind, path: str) -> BaseModel | None:
        assert kind.fields is not None
        wanted = [*kind.fields.model_fields]
        data = {key: raw[key] for key in wanted if key in raw}
        try:
            return kind.fields.model_validate(data)
        except ValidationError as exc:
            self.problems.extend(translate(exc, raw, path, kind.fields, "field"))
            return None

    def _leaf(self, raw: YMap, kind: Kind, path: str) -> NodeSpec | None:
        type_name = raw[kind.key]
        type_loc = raw.value_loc(kind.key)
        if not isinstance(type_name, str) or not type_name:
            self.add(type_loc, f"{path}.{kind.key}", f"expected a registered {kind.key} name, got {type_name!r}")
            return None
        name = raw.get("name", snake_case(type_name))
        if not isinstance(name, str) or not name:
            self.add(raw.value_loc("name"), f"{path}.name", f"expected a non-empty node name, got {name!r}")
            name = snake_case(type_name)
        spec = NodeSpec(kind=kind.key, name=name, loc=raw.key_loc(kind.key), path=path, type_name=type_name,
                        included_from=self._origin)
        try:
            cls = self.registry.get(kind.key, type_name)
        except UsageError as exc:
            other = "condition" if kind.key == "skill" else "skill"
            message = str(exc)
            if self.registry.has(other, type_name):
                message = f"{type_name!r} is a {other}, not a {kind.key} (write '{other}: {type_name}')"
            self.add(type_loc, f"{path}.{kind.key}", message)
            return spec
        params = raw.get("params")
        if params is None:
            params = YMap(raw.loc)
        if not isinstance(params, YMap):
            self.add(raw.value_loc("params"), f"{path}.params", f"expected a mapping of parameters, got {params!r}")
            return spec
        try:
            spec.params = cls.Params.model_validate(dict(params))
        except ValidationError as exc:
            self.problems.extend(translate(exc, params, f"{path}.params", cls.Params, "parameter"))
        return spec

    # --- semantics -----------------------------------------------------------------------------------

    def _parallel_selected(self, raw: YMap, spec: NodeSpec, path: str) -> None:
        fields = spec.fields
        if not isinstance(fields, ParallelFields):
            return
        if fields.policy == "success_on_selected":
            if not fields.selected:
                self.add(raw.key_loc("policy"), f"{path}.selected",
                         "policy success_on_selected needs 'selected': the names of the children that must succeed")
                return
            names = [child.name for child in spec.children]
            for i, name in enumerate(fields.selected):
                if name not in names:
                    selected = raw["selected"]
                    loc = selected.item_loc(i) if isinstance(selected, YList) else raw.value_loc("selected")
                    self.add(loc, f"{path}.selected[{i}]",
                             f"{name!r} is not a child of {spec.name!r}{did_you_mean(name, names)} "
                             f"(children: {', '.join(names)})")
        elif fields.selected is not None:
            self.add(raw.key_loc("selected"), f"{path}.selected",
                     f"'selected' is only used with policy success_on_selected, not {fields.policy}")

    def _unique_names(self, root: NodeSpec) -> None:
        seen: dict[str, NodeSpec] = {}
        for spec in root.walk():
            first = seen.get(spec.name)
            if first is None:
                seen[spec.name] = spec
                continue
            hint = " (give one a 'name:')" if spec.kind in ("skill", "condition") else ""
            self.add(spec.loc, spec.path, f"duplicate node name {spec.name!r} (first at {first.loc}); "
                                          f"node names must be unique{hint}")
