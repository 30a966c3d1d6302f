"""Node names: the rule a name follows, and the one name space a tree shares with its abort policy.

`--set NODE.PARAM=VALUE`, snapshots, `rvc-bt watch`, logs and dot files address nodes by name, so a name
is an identifier (no dot to split `--set`, no space) and names are unique across the file's `root:` and
`abort:` trees. Names holding an undefined `${...}` (`Unresolved`) are skipped: that is reported already.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from rvc_bt.tree.source import Problem, Unresolved
from rvc_bt.tree.spec import NodeSpec

#: A node name: ASCII letters, digits, `_` and `-`, starting with a letter or `_`. No dot (it would split
#: `--set NODE.PARAM=VALUE`), no space or punctuation (names appear in logs, snapshots and dot files).
NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
NAME_RULE = "ASCII letters, digits, '_' and '-', starting with a letter or '_'"


def name_problem(name: str) -> str | None:
    """Why `name` is not a valid node name (None when it is): the characters refused, and the rule."""
    if NAME_RE.fullmatch(name):
        return None
    bad = sorted({c for c in name if not (c.isascii() and (c.isalnum() or c in "_-"))})
    if not bad:
        return f"invalid node name {name!r}: it must start with a letter or '_' (a node name has only {NAME_RULE})"
    why = " (a '.' would split --set NODE.PARAM=VALUE)" if "." in bad else ""
    return (f"invalid node name {name!r}: {', '.join(repr(c) for c in bad)} not allowed{why}; "
            f"a node name has only {NAME_RULE}")


def duplicate_names(subtrees: Sequence[NodeSpec]) -> list[Problem]:
    """A problem for each node whose name an earlier node of `subtrees` (walked in order) already has."""
    problems: list[Problem] = []
    seen: dict[str, NodeSpec] = {}
    repeated: dict[tuple[str, str], list[str]] = {}  # (first include, second include) -> the names both hold
    for subtree in subtrees:
        for spec in subtree.walk():
            if isinstance(spec.name, Unresolved):
                continue
            first = seen.setdefault(spec.name, spec)
            if first is spec:
                continue
            if first.loc == spec.loc and "<" in spec.path and _include_of(first.path) != _include_of(spec.path):
                # one file included twice: every node of it clashes; say so once
                names = repeated.setdefault((_include_of(first.path), _include_of(spec.path)), [])
                names.append(spec.name)
                if len(names) == 1:
                    problems.append(Problem(spec.loc, _include_of(spec.path), ""))
                continue
            hint = " (give one a 'name:')" if spec.kind in ("skill", "condition") else ""
            across = (" across the tree and its abort policy (one name space)"
                      if _tree_of(first.path) != _tree_of(spec.path) else "")
            problems.append(Problem(spec.loc, spec.path, f"duplicate node name {spec.name!r} (first at "
                                                         f"{first.loc}); node names must be unique{across}{hint}"))
    for (first_at, again_at), names in repeated.items():
        shown = ", ".join(repr(n) for n in names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")
        message = (f"the file included at {first_at} is included again here: its {len(names)} node name(s) "
                   f"({shown}) would repeat; include it once, or give its names a ${{...}} parameter "
                   f"(e.g. `name: \"${{side}}_lower\"`) and pass each include its own value")
        problems = [Problem(p.loc, p.path, message) if p.path == again_at and not p.message else p for p in problems]
    return problems


def _include_of(path: str) -> str:
    """The node path up to the include that brought a node in (`root.children[1]<x.yaml>`), else the path."""
    end = path.find(">")
    return path[:end + 1] if end >= 0 else path


def _tree_of(path: str) -> str:
    """`root` or `abort`: which top-level tree a node path is in."""
    return re.split(r"[.\[<]", path, maxsplit=1)[0]
