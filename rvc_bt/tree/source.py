"""Line/column-aware YAML: mappings and lists that remember where each key and item sits in which file.

`load_source(path)` parses a tree file into plain dict/list/scalar values (so pydantic and the rest of the
loader see ordinary data), except that every mapping is a `YMap` and every list a `YList` carrying the
`Loc` (file, 1-based line, 1-based column) of itself, of each key and of each value. Errors found later
point at these locations. Syntax errors and duplicate keys become `Problem`s with their own line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml


@dataclass(frozen=True)
class Loc:
    """A place in a tree file (1-based line and column, as editors count)."""

    file: Path
    line: int
    col: int

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.col}"


@dataclass(frozen=True)
class Problem:
    """One validation error: where, which node path, and what is wrong (expected vs actual)."""

    loc: Loc
    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.loc}: {self.path}: {self.message}" if self.path else f"{self.loc}: {self.message}"


class YMap(dict[str, Any]):
    """A YAML mapping with the location of the mapping, of each key and of each value."""

    loc: Loc
    key_locs: dict[str, Loc]
    value_locs: dict[str, Loc]
    #: key → the `--set` argument that put its value there (named in errors about that value).
    notes: dict[str, str]
    #: The include file this mapping is the root of ("" when it was written in place).
    origin: str

    def __init__(self, loc: Loc) -> None:
        super().__init__()
        self.loc = loc
        self.key_locs = {}
        self.value_locs = {}
        self.notes = {}
        self.origin = ""

    def key_loc(self, key: str) -> Loc:
        """Where `key` is written, else where the mapping starts."""
        return self.key_locs.get(key, self.loc)

    def value_loc(self, key: str) -> Loc:
        """Where the value of `key` is written, else where the mapping starts."""
        return self.value_locs.get(key, self.loc)

    def set(self, key: str, value: Any, loc: Loc) -> None:
        """Set `key` to `value`, recording `loc` for both key and value (overrides, substitutions)."""
        self[key] = value
        self.key_locs.setdefault(key, loc)
        self.value_locs[key] = loc


class YList(list[Any]):
    """A YAML sequence with the location of the sequence and of each item."""

    loc: Loc
    item_locs: list[Loc]

    def __init__(self, loc: Loc) -> None:
        super().__init__()
        self.loc = loc
        self.item_locs = []

    def item_loc(self, index: int) -> Loc:
        """Where item `index` is written, else where the sequence starts."""
        return self.item_locs[index] if 0 <= index < len(self.item_locs) else self.loc


def loc_of(value: Any, fallback: Loc) -> Loc:
    """The location a located value carries, else `fallback`."""
    return value.loc if isinstance(value, YMap | YList) else fallback


class _Converter:
    """Turns a composed YAML node graph into YMap/YList/scalars, collecting duplicate-key problems."""

    def __init__(self, path: Path, loader: yaml.SafeLoader) -> None:
        self.path = path
        self.loader = loader
        self.problems: list[Problem] = []

    def loc(self, node: yaml.Node) -> Loc:
        return Loc(self.path, node.start_mark.line + 1, node.start_mark.column + 1)

    def convert(self, node: yaml.Node) -> Any:
        if isinstance(node, yaml.MappingNode):
            self.loader.flatten_mapping(node)  # resolves YAML merge keys (<<)
            out = YMap(self.loc(node))
            for key_node, value_node in node.value:
                key = self.convert(key_node)
                if not isinstance(key, str):
                    self.problems.append(Problem(self.loc(key_node), "",
                                                 f"mapping keys must be strings, got {key!r}"))
                    key = str(key)
                if key in out:
                    first = out.key_locs[key]
                    self.problems.append(Problem(self.loc(key_node), "",
                                                 f"duplicate key {key!r} (first at line {first.line})"))
                    continue
                out[key] = self.convert(value_node)
                out.key_locs[key] = self.loc(key_node)
                out.value_locs[key] = self.loc(value_node)
            return out
        if isinstance(node, yaml.SequenceNode):
            seq = YList(self.loc(node))
            for item in node.value:
                seq.append(self.convert(item))
                seq.item_locs.append(self.loc(item))
            return seq
        return self.loader.construct_object(node, deep=True)


def parse_text(text: str, path: Path) -> tuple[Any, list[Problem]]:
    """Parse YAML `text` (named `path` in messages) → (located document or None, problems)."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None, [Problem(Loc(path, 1, 1), "", "the file is empty; expected a mapping with version and root")]
        converter = _Converter(path, loader)
        return converter.convert(node), converter.problems
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        loc = Loc(path, mark.line + 1, mark.column + 1) if mark is not None else Loc(path, 1, 1)
        what = ": ".join(part for part in (exc.context, exc.problem) if part)
        return None, [Problem(loc, "", f"YAML syntax error: {what}")]
    except yaml.YAMLError as exc:
        return None, [Problem(Loc(path, 1, 1), "", f"YAML error: {exc}")]
    finally:
        loader.dispose()


def parse_scalar(text: str) -> Any:
    """Parse `text` as a YAML value (for --set VALUE): `30` → 30, `0.5` → 0.5, `true` → True, `abc` → 'abc'."""
    try:
        return yaml.safe_load(text) if text.strip() else text
    except yaml.YAMLError:
        return text


def load_source(path: Path) -> tuple[Any, list[Problem]]:
    """Read and parse the tree file at `path`; an unreadable file is a problem, not an exception."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, [Problem(Loc(path, 1, 1), "", "no such file")]
    except (OSError, UnicodeDecodeError) as exc:
        return None, [Problem(Loc(path, 1, 1), "", f"cannot read the file: {exc}")]
    return parse_text(text, path)
