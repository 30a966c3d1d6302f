"""Reading a tree document: top-level keys, `${name}` substitution, and `include:` splicing with cycle checks.

`load_document(path)` returns the located root node of a file with every `include:` node replaced by the
root of the included file (its `${...}` scalars filled from the include's `params`, defaults from that
file's own `params:`). Include paths are relative to the including file. Problems are collected, not raised.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rvc_bt.tree.registry import did_you_mean
from rvc_bt.tree.source import MAX_NODES, Loc, Problem, Unresolved, YList, YMap, count_nodes, describe, load_source
from rvc_bt.tree.spec import KINDS

SUPPORTED_VERSIONS = (1,)
#: The most included files one tree may load, counting repeats. An include of a file that includes
#: another twice, and so on, doubles per level: 14 files of 8 lines stood for 16 000 nodes.
MAX_INCLUDES = 500
TOP_KEYS = ("version", "name", "params", "root", "abort")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_WHOLE = re.compile(r"^\$\{([^}]*)\}$")  # as _PART reads names: a whole reference keeps its value's type
_PART = re.compile(r"\$\{([^}]*)\}")


@dataclass(frozen=True)
class Site:
    """Where a file is included: the include node's path, where its `include:` value is written, the target
    as written, and the include's `params:` (None when it gives none)."""

    path: str
    loc: Loc
    target: str
    params: YMap | None = None

    @property
    def root_path(self) -> str:
        """The node path of the included root, as validation names it: `root.children[3]<insert.yaml>`."""
        return f"{self.path}<{self.target}>"


@dataclass
class _Budget:
    """What one tree has loaded so far, across all its includes: included files and located values."""

    includes: int = 0
    nodes: int = 0


class Document:
    """One loaded file: its display name, its declared params, and its (include-expanded) root node."""

    def __init__(self, path: Path, name: str, root: Any, abort: Any = None) -> None:
        self.path = path
        self.name = name
        self.root = root
        self.abort = abort  # the abort policy's node (None when the file has none)


def load_document(path: Path, problems: list[Problem], site: Site | None = None,
                  chain: tuple[Path, ...] = (), budget: _Budget | None = None) -> Document | None:
    """Load `path` (included at `site` through `chain`, or the top file when `site` is None), appending every
    problem; a problem about the included file as a whole (syntax, top level) also names the include site.
    `budget` counts what the whole tree has loaded so far (a fresh one for the top file)."""
    start = len(problems)
    try:
        return _load(path, problems, site, chain, budget if budget is not None else _Budget())
    finally:
        if site is not None:
            _note_site(problems, start, path, site)


def _load(path: Path, problems: list[Problem], site: Site | None, chain: tuple[Path, ...],
          budget: _Budget) -> Document | None:
    data, found = load_source(path)
    problems.extend(found)
    if data is None:
        return None
    top = Loc(path, 1, 1)
    budget.nodes += count_nodes(data)
    if budget.nodes > MAX_NODES:
        where = f" (included from {site.loc} at {site.path})" if site is not None else ""
        problems.append(Problem(top, "", f"the tree expands to more than {MAX_NODES} mappings, lists and values "
                                         f"with this file{where}: files that include others several times "
                                         "multiply; a tree needs far fewer"))
        return None
    if not isinstance(data, YMap):
        problems.append(Problem(top, "", f"the file must be a mapping with version and root, "
                                         f"got {describe(data)}"))
        return None
    for key in data:
        if key not in TOP_KEYS:
            problems.append(Problem(data.key_loc(key), "", f"unknown top-level key {key!r}"
                                    f"{did_you_mean(key, TOP_KEYS)} (expected {', '.join(TOP_KEYS)})"))
    ok = _check_version(data, path, problems)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        problems.append(Problem(data.value_loc("name"), "name", f"expected a non-empty string, got {describe(name)}"))
        name = path.stem
    elif (why := _display_name_problem(name)) is not None:
        problems.append(Problem(data.value_loc("name"), "name", why))
        name = path.stem
    values = _param_values(data, site, path, problems)
    if "root" not in data:
        problems.append(Problem(top, "", "missing required key 'root' (the tree's top node)"))
        return None
    root = _top_node(data, "root", site.root_path if site is not None else "root", "sequence: NAME", values,
                     path, chain, problems, budget)
    if root is None:
        return None
    abort = None
    if data.get("abort") is not None:
        abort = _top_node(data, "abort", "abort", "skill: Retract", values, path, chain, problems, budget)
        if abort is None:
            return None
    return Document(path, name, root, abort) if ok else None


def _display_name_problem(name: str) -> str | None:
    """Why `name` cannot be a tree's display name (None when it can). It titles logs and the console and
    starts the default recording's file name, so it holds no path: no '/' or '\\', no leading '.', and no
    control characters."""
    bad = sorted({c for c in name if c in "/\\" or not c.isprintable()})
    if bad:
        return (f"invalid tree name {name!r}: {', '.join(repr(c) for c in bad)} not allowed (the name starts "
                "the recording's file name; it holds no path or control characters)")
    if name.startswith("."):
        return f"invalid tree name {name!r}: it must not start with '.' (the name starts the recording's file name)"
    return None


def _note_site(problems: list[Problem], start: int, path: Path, site: Site) -> None:
    """Add `(included from FILE:LINE:COL at NODE-PATH)` to the problems from `start` on that are about the
    included file `path` as a whole: syntax, top-level keys. Problems inside its nodes are left alone, as
    their node path already shows the include (`root.children[3]<insert.yaml>...`)."""
    for i in range(start, len(problems)):
        problem = problems[i]
        if problem.loc.file != path or problem.path.startswith(site.root_path) or "(included from " in problem.message:
            continue
        problems[i] = Problem(problem.loc, problem.path,
                              f"{problem.message} (included from {site.loc} at {site.path})")


def _top_node(data: YMap, key: str, node_path: str, example: str, values: dict[str, Any] | None, path: Path,
              chain: tuple[Path, ...], problems: list[Problem], budget: _Budget) -> Any:
    """The top-level node under `key` (root or abort), substituted and include-expanded; None if unusable.

    `node_path` names the node in problems as validation will (`root`, or `root.children[3]<insert.yaml>`
    for the root of an included file).
    """
    node = data[key]
    if not isinstance(node, YMap):
        problems.append(Problem(data.value_loc(key), key,
                                f"expected a node mapping (e.g. `{example}`), got {describe(node)}"))
        return None
    if values is not None:
        node = _substitute(node, values, data.value_loc(key), node_path, problems)
    return _expand(node, node_path, path, (*chain, path.resolve()), problems, budget)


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


def _param_values(data: YMap, site: Site | None, path: Path, problems: list[Problem]) -> dict[str, Any] | None:
    """Defaults of the file's `params:` updated with the include site's `params:`; unknown names are errors."""
    declared = data.get("params", None)
    if declared is None:
        declared = YMap(Loc(path, 1, 1))
    if not isinstance(declared, YMap):
        problems.append(Problem(data.value_loc("params"), "params",
                                f"expected a mapping of substitution names to defaults, got {describe(declared)}"))
        return None
    for key in declared:
        if not _NAME.fullmatch(key):
            problems.append(Problem(declared.key_loc(key), f"params.{key}",
                                    f"invalid substitution name {key!r}: a name has only ASCII letters, digits "
                                    "and '_', starting with a letter or '_' (written ${name})"))
    values: dict[str, Any] = dict(declared)
    given = site.params if site is not None and site.params is not None else YMap(Loc(path, 1, 1))
    for key, value in given.items():
        if key not in declared:
            assert site is not None
            problems.append(Problem(given.key_loc(key), f"{site.path}.params.{key}",
                                    f"{path.name} declares no parameter {key!r}{did_you_mean(key, list(declared))}"
                                    f" (declared: {', '.join(declared) or 'none'})"))
            continue
        values[key] = value
    return values


def _substitute(value: Any, values: dict[str, Any], loc: Loc, path: str, problems: list[Problem]) -> Any:
    """Replace `${name}` in every string scalar below `value` (a whole-string reference keeps the type).

    An undefined name is reported here, once; the text that keeps it becomes `Unresolved`, which later
    checks skip, so no second error about the placeholder follows.
    """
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
    if whole and whole.group(1) in values:
        return values[whole.group(1)]
    undefined = False

    def fill(match: re.Match[str]) -> str:
        nonlocal undefined
        name = match.group(1)
        if name in values:
            return str(values[name])
        undefined = True
        problems.append(Problem(loc, path, f"undefined substitution ${{{name}}}{did_you_mean(name, list(values))}"
                                           f" (declare it under the file's params:)"))
        return match.group(0)

    text = _PART.sub(fill, value)
    return Unresolved(text) if undefined else text


def _expand(node: Any, path: str, file: Path, chain: tuple[Path, ...], problems: list[Problem],
            budget: _Budget) -> Any:
    """Replace include nodes below (and at) `node` by the included roots; recurse into node positions."""
    if not isinstance(node, YMap):
        return node
    if "include" in node:
        return _include(node, path, file, chain, problems, budget)
    for key in ("children", "while"):
        items = node.get(key)
        if isinstance(items, YList):
            for i in range(len(items)):
                items[i] = _expand(items[i], f"{path}.{key}[{i}]", file, chain, problems, budget)
    if "child" in node:
        node["child"] = _expand(node["child"], f"{path}.child", file, chain, problems, budget)
    return node


def _include(node: YMap, path: str, file: Path, chain: tuple[Path, ...], problems: list[Problem],
             budget: _Budget) -> Any:
    for key in node:
        if key not in ("include", "name", "params"):
            hint = did_you_mean(key, ["name", "params"])
            extra = " (an include node takes only include, name, params)" if not hint else ""
            problems.append(Problem(node.key_loc(key), path, f"unknown key {key!r} for include{hint}{extra}"))
    target = node["include"]
    if isinstance(target, Unresolved):
        return None  # its undefined ${...} is reported
    if not isinstance(target, str) or not target:
        problems.append(Problem(node.value_loc("include"), path,
                                f"include: expected a file path, got {describe(target)}"))
        return None
    included = (file.parent / target)
    resolved = included.resolve()
    if resolved in chain:
        names = [p.name for p in (*chain[chain.index(resolved):], resolved)]
        problems.append(Problem(node.value_loc("include"), path, f"include cycle: {' → '.join(names)}"))
        return None
    if included.is_dir():
        problems.append(Problem(node.value_loc("include"), path,
                                f"include {target!r}: is a folder (looked at {included}); expected a tree "
                                "file, e.g. insert.yaml, relative to the including file"))
        return None
    if not included.is_file():
        problems.append(Problem(node.value_loc("include"), path,
                                f"include {target!r}: no such file (looked for {included})"))
        return None
    params = node.get("params")
    if params is not None and not isinstance(params, YMap):
        problems.append(Problem(node.value_loc("params"), f"{path}.params",
                                f"expected a mapping of substitutions, got {describe(params)}"))
        params = None
    budget.includes += 1
    if budget.includes > MAX_INCLUDES:
        problems.append(Problem(node.value_loc("include"), path,
                                f"include {target!r}: the tree loads more than {MAX_INCLUDES} included files "
                                "(counting every include of every included file); a tree needs far fewer"))
        return None
    doc = load_document(included, problems, Site(path, node.value_loc("include"), target, params), chain, budget)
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
