"""Structure, per-node schema and semantic checks of an include-expanded tree → `NodeSpec`s and problems.

Stages: the file's syntax and top level were checked by `include.load_document`; here each node must
have exactly one known kind key and only the keys that kind takes (structure), composite/decorator
fields and plug-in params must satisfy their pydantic models (schema), and names must be well formed
and unique across the tree and its abort policy, guard `while` entries must be conditions, `selected`
must name children (semantics). Every problem is kept: below a node whose kind is unknown, the nodes
are still validated, so one run reports every problem of a file. A value holding an undefined `${...}`
(`Unresolved`) was reported by the include stage and is skipped here.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from pydantic import BaseModel, ValidationError

from rvc_bt.errors import UsageError
from rvc_bt.plugins.base import PluginParams
from rvc_bt.tree.messages import translate
from rvc_bt.tree.names import duplicate_names, name_problem
from rvc_bt.tree.registry import Registry, did_you_mean
from rvc_bt.tree.scalars import bool_number_problems
from rvc_bt.tree.source import Loc, Problem, Unresolved, YList, YMap, describe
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
    """Walks located nodes, building `NodeSpec`s and appending `Problem`s.

    One validator checks a file's trees (`tree` for the root, then for the abort policy); `check_names`
    then checks that node names are unique across all of them (they share one name space).
    """

    def __init__(self, registry: Registry, problems: list[Problem]) -> None:
        self.registry = registry
        self.problems = problems
        self._origin = ""  # the include file of the node being validated ("" for the top file)
        #: Subtrees validated so far, in order: each tree's root spec, and the nodes found below a node
        #: that has no spec (unknown kind), which must not share names either.
        self._subtrees: list[NodeSpec] = []
        self._detached: list[NodeSpec] = []

    def add(self, loc: Loc, path: str, message: str) -> None:
        self.problems.append(Problem(loc, path, message))

    def tree(self, root: YMap, path: str = "root") -> NodeSpec | None:
        """Validate the whole tree under `root` (name uniqueness is `check_names`, over every tree)."""
        self._detached = []
        spec = self.node(root, path, root.loc)
        self._subtrees.extend([spec, *self._detached] if spec is not None else self._detached)
        self._detached = []
        return spec

    def node(self, raw: Any, path: str, loc: Loc) -> NodeSpec | None:
        """Validate one node and (recursively) what is below it."""
        if raw is None or isinstance(raw, Unresolved):
            return None  # an include that failed, or an undefined ${...}: already reported
        if not isinstance(raw, YMap):
            self.add(loc, path, f"expected a node mapping with one kind key ({_KIND_LIST}), got {describe(raw)}")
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
            self._salvage(raw, path)
            return None
        if len(keys) > 1:
            self.add(raw.key_loc(keys[1]), path,
                     f"a node has exactly one kind key, got {' and '.join(repr(k) for k in keys)}")
            self._salvage(raw, path)
            return None
        kind = KINDS[keys[0]]
        self._unknown_keys(raw, kind, path)
        if kind.family == "leaf":
            return self._leaf(raw, kind, path)
        name = raw[kind.key]
        if not isinstance(name, str) or not name:
            self.add(raw.value_loc(kind.key), f"{path}.{kind.key}",
                     f"expected the node name after '{kind.key}:', got {describe(name)}")
            name = f"<{kind.key} at {raw.loc.line}:{raw.loc.col}>"
        else:
            self._check_name(name, raw.value_loc(kind.key), f"{path}.{kind.key}")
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

    def _salvage(self, raw: YMap, path: str) -> None:
        """Validate the nodes under a node whose kind is unknown or ambiguous: their problems are reported
        in the same run, and their names still count as taken."""
        for key in ("while", "children"):
            items = raw.get(key)
            if isinstance(items, YList):
                for i, item in enumerate(items):
                    self._keep(self.node(item, f"{path}.{key}[{i}]", items.item_loc(i)))
        if isinstance(raw.get("child"), YMap):
            self._keep(self.node(raw["child"], f"{path}.child", raw.value_loc("child")))

    def _keep(self, spec: NodeSpec | None) -> None:
        if spec is not None:
            self._detached.append(spec)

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
            if not isinstance(items, Unresolved):
                self.add(raw.value_loc("children"), f"{path}.children",
                         f"expected a list of nodes, got {describe(items)}")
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
        if isinstance(items, Unresolved):
            return []
        if not isinstance(items, YList) or not items:
            loc = raw.value_loc("while") if "while" in raw else raw.key_loc(kind.key)
            self.add(loc, f"{path}.while", f"{kind.key} needs 'while': a non-empty list of condition nodes, "
                                           f"got {describe(items)}")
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

    def _validated(self, model: type[BaseModel], where: YMap, data: dict[str, Any], path: str,
                   what: str) -> BaseModel | None:
        """`data` (the values of `where` that `model` is to check) as `model`; None on any problem, each
        reported. Booleans and numbers are not interchangeable, as pydantic's lax mode would have them
        (`duration_s: true` → 1.0)."""
        mixed, fields = bool_number_problems(model, where, path)
        self.problems.extend(mixed)
        try:
            validated = model.model_validate(data)
        except ValidationError as exc:
            self.problems.extend(translate(exc, where, path, model, what, fields))
            return None
        return None if mixed else validated

    def _fields(self, raw: YMap, kind: Kind, path: str) -> BaseModel | None:
        assert kind.fields is not None
        data = {key: raw[key] for key in kind.fields.model_fields if key in raw}
        return self._validated(kind.fields, raw, data, path, "field")

    def _leaf(self, raw: YMap, kind: Kind, path: str) -> NodeSpec | None:
        type_name = raw[kind.key]
        type_loc = raw.value_loc(kind.key)
        if isinstance(type_name, Unresolved):
            return None
        if not isinstance(type_name, str) or not type_name:
            self.add(type_loc, f"{path}.{kind.key}",
                     f"expected a registered {kind.key} name, got {describe(type_name)}")
            return None
        name = raw.get("name", snake_case(type_name))
        if not isinstance(name, str) or not name:
            self.add(raw.value_loc("name"), f"{path}.name", f"expected a non-empty node name, got {describe(name)}")
            name = f"<{kind.key} at {raw.loc.line}:{raw.loc.col}>"  # reported: no false duplicate follows
        elif "name" in raw:
            self._check_name(name, raw.value_loc("name"), f"{path}.name")
        else:
            self._check_name(name, type_loc, f"{path}.{kind.key}", f" (the default name from {type_name!r}; "
                                                                   "give the node a 'name:')")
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
            if not isinstance(params, Unresolved):
                self.add(raw.value_loc("params"), f"{path}.params",
                         f"expected a mapping of parameters, got {describe(params)}")
            return spec
        validated = self._validated(cls.Params, params, dict(params), f"{path}.params", "parameter")
        spec.params = validated if isinstance(validated, PluginParams) else None
        return spec

    # --- semantics -----------------------------------------------------------------------------------

    def _parallel_selected(self, raw: YMap, spec: NodeSpec, path: str) -> None:
        fields = spec.fields
        if not isinstance(fields, ParallelFields):
            return

        def set_note(*keys: str) -> str:  # `(from --set ...)` for the fields an override wrote
            notes = [raw.notes[k] for k in keys if k in raw.notes]
            return "".join(f" (from --set {n})" for n in notes)

        if fields.policy == "success_on_selected":
            if not fields.selected:
                self.add(raw.key_loc("policy"), f"{path}.selected",
                         "policy success_on_selected needs 'selected': the names of the children that must succeed"
                         + set_note("policy", "selected"))
                return
            names = [child.name for child in spec.children]
            selected = raw["selected"]
            for i, name in enumerate(fields.selected):
                if isinstance(selected, YList) and isinstance(selected[i], Unresolved):
                    continue  # its undefined ${...} is reported
                if name not in names:
                    loc = selected.item_loc(i) if isinstance(selected, YList) else raw.value_loc("selected")
                    self.add(loc, f"{path}.selected[{i}]",
                             f"{name!r} is not a child of {spec.name!r}{did_you_mean(name, names)} "
                             f"(children: {', '.join(names)})" + set_note("selected"))
        elif fields.selected is not None:
            self.add(raw.key_loc("selected"), f"{path}.selected",
                     f"'selected' is only used with policy success_on_selected, not {fields.policy}"
                     + set_note("policy", "selected"))
        if fields.policy == "success_on_one" and fields.synchronise:
            # py_trees' SuccessOnOne takes no synchronise: it would be dropped without a word.
            self.add(raw.key_loc("synchronise"), f"{path}.synchronise",
                     "'synchronise' is only used with policy success_on_all or success_on_selected, not "
                     "success_on_one" + set_note("policy", "synchronise"))

    def _check_name(self, name: str, loc: Loc, path: str, hint: str = "") -> None:
        if isinstance(name, Unresolved):
            return  # its undefined ${...} is reported
        problem = name_problem(name)
        if problem is not None:
            self.add(loc, path, problem + hint)

    def check_names(self) -> None:
        """Every node name once across all trees validated so far (the tree and its abort policy)."""
        self.problems.extend(duplicate_names(self._subtrees))
