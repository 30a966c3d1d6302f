"""Reading a tree document: top-level keys, `${name}` substitution, and `include:` splicing with cycle checks.

`load_document(path)` returns the located root node of a file with every `include:` node replaced by the
root of the included file (its `${...}` scalars filled from the include's `params`, defaults from that
file's own `params:`). Include paths are relative to the including file. Problems are collected, not raised.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from rvc_bt.tree.registry import did_you_mean
from rvc_bt.tree.source import Loc, Problem, YList, YMap, load_source
from rvc_bt.tree.spec import KINDS

SUPPORTED_VERSIONS = (1,)
TOP_KEYS = ("version", "name", "params", "root", "abort")
_WHOLE = re.compile(r"^\$\{([A-Za-z_][A-Za-z0-9_]*)\}$")
_PART = re.compile(r"\$\{([^}]*)\}")


class Document:
    """One loaded file: its display name, its declared params, and its (include-expanded) root node."""

    def __init__(self, path: Path, name: str, root: Any, abort: Any = None) -> None:
        self.path = path
        self.name = name
        self.root = root
        self.abort = abort  # the abort policy's node (None when the file has none)


def load_document(path: Path, problems: list[Problem], params: YMap | None = None,
                  chain: tuple[Path, ...] = (), site: str = "") -> Document | None:
    """Load `path` (included at node path `site` with `params` through `chain`), appending every problem."""
    data, found = load_source(path)
    problems.extend(found)
    if data is None:
        return None
    top = Loc(path, 1, 1)
    if not isinstance(data, YMap):
        problems.append(Problem(top, "", f"the file must be a mapping with version and root, "
                                         f"got {type(data).__name__}"))
        return None
    for key in data:
        if key not in TOP_KEYS:
            problems.append(Problem(data.key_loc(key), "", f"unknown top-level key {key!r}"
                                    f"{did_you_mean(key, TOP_KEYS)} (expected {', '.join(TOP_KEYS)})"))
    ok = _check_version(data, path, problems)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        problems.append(Problem(data.value_loc("name"), "name", f"expected a non-empty string, got {name!r}"))
        name = path.stem
    values = _param_values(data, params, path, problems, site)
    if "root" not in data:
        problems.append(Problem(top, "", "missing required key 'root' (the tree's top node)"))
        return None
    root = _top_node(data, "root", "sequence: NAME", values, path, chain, problems)
    if root is None:
        return None
    abort = None
    if data.get("abort") is not None:
        abort = _top_node(data, "abort", "skill: Retract", values, path, chain, problems)
        if abort is None:
            return None
    return Document(path, name, root, abort) if ok else None


def _top_node(data: YMap, key: str, example: str, values: dict[str, Any] | None, path: Path,
              chain: tuple[Path, ...], problems: list[Problem]) -> Any:
    """The top-level node under `key` (root or abort), substituted and include-expanded; None if unusable."""
    node = data[key]
    if not isinstance(node, YMap):
        problems.append(Problem(data.value_loc(key), key,
                                f"expected a node mapping (e.g. `{example}`), got {_type(node)}"))
        return None
    if values is not None:
        node = _substitute(node, values, data.value_loc(key), key, problems)
    return _expand(node, key, path, (*chain, path.resolve()), problems)


def _type(value: Any) -> str:
    return "nothing" if value is None else ("a list" if isinstance(value, list) else repr(value))


def _check_version(data: YMap, path: Path, problems: list[Problem]) -> bool:
    if "version" not in data:
        problems.append(Problem(Loc(path, 1, 1), "", "missing required key 'version' (expected version: 1)"))
        return False
    version = data["version"]
    if isinstance(version, bool) or version not in SUPPORTED_VERSIONS:
        problems.append(Problem(data.value_loc("version"), "version",
                                f"unsupported tree format version {version!r}; expected 1"))
        return False
    return True


def _param_values(data: YMap, given: YMap | None, path: Path, problems: list[Problem],
                  site: str) -> dict[str, Any] | None:
    """Defaults of the file's `params:` updated with `given` (from the include site); unknown names are errors."""
    declared = data.get("params", None)
    if declared is None:
        declared = YMap(Loc(path, 1, 1))
    if not isinstance(declared, YMap):
        problems.append(Problem(data.value_loc("params"), "params",
                                f"expected a mapping of substitution names to defaults, got {_type(declared)}"))
        return None
    values: dict[str, Any] = dict(declared)
    for key, value in (given or {}).items():
        if key not in declared:
            assert given is not None
            problems.append(Problem(given.key_loc(key), f"{site}.params.{key}",
                                    f"{path.name} declares no parameter {key!r}{did_you_mean(key, list(declared))}"
                                    f" (declared: {', '.join(declared) or 'none'})"))
            continue
        values[key] = value
    return values


def _substitute(value: Any, values: dict[str, Any], loc: Loc, path: str, problems: list[Problem]) -> Any:
    """Replace `${name}` in every string scalar below `value` (a whole-string reference keeps the type)."""
    if isinstance(value, YMap):
        for key in list(value):
            value[key] = _substitute(value[key], values, value.value_loc(key), f"{path}.{key}", problems)
        return value
    if isinstance(value, YList):
        for i in range(len(value)):
            value[i] = _substitute(value[i], values, value.item_loc(i), f"{path}[{i}]", problems)
        return value
    if not isinstance(value, str) or "${" not in value:
        return value
    whole = _WHOLE.match(value)
    if whole:
        name = whole.group(1)
        if name in values:
            return values[name]
        problems.append(Problem(loc, path, f"undefined substitution ${{{name}}}{did_you_mean(name, list(values))}"
                                           f" (declare it under the file's params:)"))
        return value

    def fill(match: re.Match[str]) -> str:
        name = match.group(1)
        if name in values:
            return str(values[name])
        problems.append(Problem(loc, path, f"undefined substitution ${{{name}}}{did_you_mean(name, list(values))}"
                                           f" (declare it under the file's params:)"))
        return match.group(0)

    return _PART.sub(fill, value)


def _expand(node: Any, path: str, file: Path, chain: tuple[Path, ...], problems: list[Problem]) -> Any:
    """Replace include nodes below (and at) `node` by the included roots; recurse into node positions."""
    if not isinstance(node, YMap):
        return node
    if "include" in node:
        return _include(node, path, file, chain, problems)
    for key in ("children", "while"):
        items = node.get(key)
        if isinstance(items, YList):
            for i in range(len(items)):
                items[i] = _expand(items[i], f"{path}.{key}[{i}]", file, chain, problems)
    if "child" in node:
        node["child"] = _expand(node["child"], f"{path}.child", file, chain, problems)
    return node


def _include(node: YMap, path: str, file: Path, chain: tuple[Path, ...], problems: list[Problem]) -> Any:
    for key in node:
        if key not in ("include", "name", "params"):
            hint = did_you_mean(key, ["name", "params"])
            extra = " (an include node takes only include, name, params)" if not hint else ""
            problems.append(Problem(node.key_loc(key), path, f"unknown key {key!r} for include{hint}{extra}"))
    target = node["include"]
    if not isinstance(target, str) or not target:
        problems.append(Problem(node.value_loc("include"), path, f"include: expected a file path, got {_type(target)}"))
        return node
    included = (file.parent / target)
    resolved = included.resolve()
    if resolved in chain:
        names = [p.name for p in (*chain[chain.index(resolved):], resolved)]
        problems.append(Problem(node.value_loc("include"), path, f"include cycle: {' → '.join(names)}"))
        return None
    if not included.is_file():
        problems.append(Problem(node.value_loc("include"), path,
                                f"include {target!r}: no such file (looked for {included})"))
        return None
    params = node.get("params")
    if params is not None and not isinstance(params, YMap):
        problems.append(Problem(node.value_loc("params"), f"{path}.params",
                                f"expected a mapping of substitutions, got {_type(params)}"))
        params = None
    doc = load_document(included, problems, params, chain, path)
    if doc is None:
        return None
    root = doc.root
    if isinstance(root, YMap):
        root.origin = target
        name = node.get("name")
        if name is not None:
            _rename(root, name, node.value_loc("name"))
    return root


def _rename(root: YMap, name: Any, loc: Loc) -> None:
    """Give an included root the include node's `name:` (the kind value, or `name:` for a leaf)."""
    for key in root:
        kind = KINDS.get(key)
        if kind is None:
            continue
        if kind.family == "leaf":
            root.set("name", name, loc)
        else:
            root.set(key, name, loc)
        return
