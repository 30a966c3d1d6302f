"""Line/column-aware YAML: mappings and lists that remember where each key and item sits in which file.

`load_source(path)` parses a tree file into plain dict/list/scalar values (so pydantic and the rest of the
loader see ordinary data), except that every mapping is a `YMap` and every list a `YList` carrying the
`Loc` (file, 1-based line, 1-based column) of itself, of each key and of each value. Errors found later
point at these locations. Syntax errors and duplicate keys become `Problem`s with their own line, and so
do an alias that contains itself (a cycle) and nesting deeper than `MAX_DEPTH` — both are refused before
the recursive YAML composer sees them, so a hostile file gives a message, never a RecursionError.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rvc_bt.errors import short_repr

#: The deepest nesting of mappings and lists a tree file may have (a real tree needs a few dozen levels at
#: most); deeper files are refused before recursion in the YAML composer or in our own walks can overflow.
MAX_DEPTH = 100
#: The most mappings, lists and scalars a tree file may expand to. Aliases copy what they name, so a few
#: lines of nested aliases ("billion laughs") can stand for billions of nodes; a real tree has hundreds.
MAX_NODES = 100_000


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


class Unresolved(str):
    """Text that kept a `${name}` because `name` is undefined (already reported where it is written).

    Later checks skip such a value, so the one root cause is not followed by a cascade of type errors
    (`'${hold}': input should be a valid number`) about the placeholder text.
    """


def describe(value: Any) -> str:
    """What `value` is, in the words of the YAML it came from: `a list`, `a mapping`, `nothing`, `true`, `3`.

    Messages use this rather than a Python type name, so no internal class (`YList`, `YMap`) leaks.
    """
    if value is None:
        return "nothing"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return f"a list of {len(value)}" if value else "an empty list"
    if isinstance(value, dict):
        return "a mapping" if value else "an empty mapping"
    if isinstance(value, str):
        return f"the text {short_repr(value)}"
    return short_repr(value)


def count_nodes(value: Any) -> int:
    """How many mappings, lists and scalars `value` holds, itself included (no recursion)."""
    count, stack = 0, [value]
    while stack:
        item = stack.pop()
        count += 1
        if isinstance(item, dict):
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return count


def loc_of(value: Any, fallback: Loc) -> Loc:
    """The location a located value carries, else `fallback`."""
    return value.loc if isinstance(value, YMap | YList) else fallback


def _mark_loc(path: Path, mark: Any) -> Loc:
    """A PyYAML mark (0-based; None when the parser has none) as a 1-based Loc in `path`."""
    return Loc(path, mark.line + 1, mark.column + 1) if mark is not None else Loc(path, 1, 1)


class _TreeLoader(yaml.SafeLoader):
    """PyYAML's safe loader, reading floats as YAML 1.2 does: `5e-2` and `1e3` are numbers (YAML 1.1, which
    PyYAML follows, wants a dot and a signed exponent, so a researcher's `5e-2` came back as text); an
    alias gives a shallow copy of the node it names, marked where the alias is written (`alias_mark`), so
    a problem about the copy points at the alias, not at the anchor."""

    def compose_node(self, parent: yaml.Node | None, index: int) -> yaml.Node | None:
        if not self.check_event(yaml.AliasEvent):
            return super().compose_node(parent, index)
        mark = self.peek_event().start_mark
        node = super().compose_node(parent, index)
        if node is None:
            return None
        alias = copy.copy(node)
        alias.start_mark = mark
        setattr(alias, "alias_mark", mark)  # noqa: B010 (a yaml.Node has no such attribute to declare)
        return alias


_TreeLoader.yaml_implicit_resolvers = {
    first: [(tag, regex) for tag, regex in resolvers if tag != "tag:yaml.org,2002:float"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_TreeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?(?:[0-9][0-9_]*)[eE][-+]?[0-9]+
                |\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))




class _Refused(Exception):
    """Internal: the file's shape is refused as a whole (alias cycle, too deep); carries the Problem."""

    def __init__(self, problem: Problem) -> None:
        super().__init__(str(problem))
        self.problem = problem


def _check_shape(text: str, path: Path) -> None:
    """Walk the YAML events (no recursion) and refuse an alias inside its own anchor or nesting > MAX_DEPTH.

    Raises:
        _Refused: at the alias, or at the collection that opens level MAX_DEPTH + 1.
        yaml.YAMLError: a syntax error (reported by the caller like any other).
    """
    loader = _TreeLoader(text)
    try:
        open_anchors: list[str | None] = []  # one per open collection, outermost first
        while loader.check_event():
            event = loader.get_event()
            if isinstance(event, yaml.CollectionStartEvent):
                open_anchors.append(event.anchor)
                if len(open_anchors) > MAX_DEPTH:
                    raise _Refused(Problem(_mark_loc(path, event.start_mark), "",
                                           f"nested deeper than {MAX_DEPTH} levels of mappings and lists; "
                                           "a tree file needs far fewer"))
            elif isinstance(event, yaml.CollectionEndEvent):
                open_anchors.pop()
            elif isinstance(event, yaml.AliasEvent) and event.anchor in open_anchors:
                raise _Refused(Problem(_mark_loc(path, event.start_mark), "",
                                       f"alias *{event.anchor} refers to &{event.anchor}, which contains it "
                                       "(a cycle); an alias may only repeat a finished mapping or list"))
    finally:
        loader.dispose()


class _Converter:
    """Turns a composed YAML node graph into YMap/YList/scalars, collecting duplicate-key problems."""

    def __init__(self, path: Path, loader: yaml.SafeLoader) -> None:
        self.path = path
        self.loader = loader
        self.problems: list[Problem] = []
        self._depth = 0
        self._nodes = 0
        self._alias_loc: Loc | None = None

    def loc(self, node: yaml.Node) -> Loc:
        if self._alias_loc is not None:
            return self._alias_loc
        return _mark_loc(self.path, node.start_mark)

    def convert(self, node: yaml.Node) -> Any:
        alias_mark = getattr(node, "alias_mark", None)
        if alias_mark is not None and self._alias_loc is None:
            self._alias_loc = _mark_loc(self.path, alias_mark)  # a copy's contents are written at the alias
            try:
                return self.convert(node)
            finally:
                self._alias_loc = None
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise _Refused(Problem(self.loc(node), "",
                                   f"expands to more than {MAX_NODES} mappings, lists and values once aliases "
                                   "are expanded (aliases that nest aliases multiply); a tree file needs far fewer"))
        if isinstance(node, yaml.CollectionNode):
            # Aliases of finished collections can still stack beyond what the text nests: count depth here too.
            self._depth += 1
            try:
                if self._depth > MAX_DEPTH:
                    raise _Refused(Problem(self.loc(node), "",
                                           f"nested deeper than {MAX_DEPTH} levels of mappings and lists "
                                           "once aliases are expanded; a tree file needs far fewer"))
                return self._convert_collection(node)
            finally:
                self._depth -= 1
        return self.loader.construct_object(node, deep=True)

    def _convert_collection(self, node: yaml.CollectionNode) -> YMap | YList:
        if isinstance(node, yaml.MappingNode):
            written = sum(1 for key_node, _ in node.value if key_node.tag != "tag:yaml.org,2002:merge")
            self.loader.flatten_mapping(node)  # resolves YAML merge keys (<<): merged pairs come first
            merged_until = len(node.value) - written
            out = YMap(self.loc(node))
            from_merge: set[str] = set()  # keys whose value a `<<` gave: a later pair may replace it
            for i, (key_node, value_node) in enumerate(node.value):
                key = self.convert(key_node)
                if not isinstance(key, str):
                    self.problems.append(Problem(self.loc(key_node), "",
                                                 f"mapping keys must be strings, got {key!r}"))
                    key = str(key)
                if key in out and key not in from_merge:
                    first = out.key_locs[key]
                    self.problems.append(Problem(self.loc(key_node), "",
                                                 f"duplicate key {key!r} (first at line {first.line})"))
                    continue
                if i < merged_until:
                    from_merge.add(key)
                else:
                    from_merge.discard(key)
                out[key] = self.convert(value_node)
                out.key_locs[key] = self.loc(key_node)
                out.value_locs[key] = self.loc(value_node)
            return out
        seq = YList(self.loc(node))
        for item in node.value:
            seq.append(self.convert(item))
            seq.item_locs.append(self.loc(item))
        return seq


def parse_text(text: str, path: Path) -> tuple[Any, list[Problem]]:
    """Parse YAML `text` (named `path` in messages) → (located document or None, problems).

    Never raises for bad input: syntax errors, alias cycles, excessive nesting and (as a last resort) a
    RecursionError all come back as a single Problem.
    """
    loader: _TreeLoader | None = None
    try:
        loader = _TreeLoader(text)  # its reader refuses control characters at once: inside the try
        _check_shape(text, path)
        node = loader.get_single_node()
        if node is None:
            return None, [Problem(Loc(path, 1, 1), "", "the file is empty; expected a mapping with version and root")]
        converter = _Converter(path, loader)
        return converter.convert(node), converter.problems
    except yaml.reader.ReaderError as exc:
        return None, [Problem(_position_loc(path, text, exc.position), "",
                              f"unacceptable character {_char_name(exc.character)} ({exc.reason}); a tree "
                              "file is printable text")]
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        loc = Loc(path, mark.line + 1, mark.column + 1) if mark is not None else Loc(path, 1, 1)
        what = ": ".join(part for part in (exc.context, exc.problem) if part)
        return None, [Problem(loc, "", f"YAML syntax error: {what}")]
    except yaml.YAMLError as exc:
        return None, [Problem(Loc(path, 1, 1), "", f"YAML error: {exc}")]
    except _Refused as exc:
        return None, [exc.problem]
    except RecursionError:
        return None, [Problem(Loc(path, 1, 1), "", "the file nests too deeply to read (Python's recursion "
                                                   f"limit); keep it under {MAX_DEPTH} levels")]
    finally:
        if loader is not None:
            loader.dispose()


def _position_loc(path: Path, text: str, position: int) -> Loc:
    """The 1-based line and column of character `position` of `text`."""
    before = text[:position]
    return Loc(path, before.count("\n") + 1, position - (before.rfind("\n") + 1) + 1)


def _char_name(character: int | str) -> str:
    """`#x0007` for a character PyYAML's reader refused (it gives a code point or, for bad bytes, an int)."""
    code = ord(character) if isinstance(character, str) else int(character)
    return f"#x{code:04x}"


def parse_scalar(text: str) -> Any:
    """Parse `text` as a YAML value (for --set VALUE): `30` → 30, `0.5` → 0.5, `true` → True, `abc` → 'abc'."""
    try:
        return yaml.load(text, Loader=_TreeLoader) if text.strip() else text
    except yaml.YAMLError:
        return text


def load_source(path: Path) -> tuple[Any, list[Problem]]:
    """Read and parse the tree file at `path`; an unreadable file is a problem, not an exception."""
    if path.is_dir():
        return None, [Problem(Loc(path, 1, 1), "", "is a folder, not a tree file (expected a YAML file)")]
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, [Problem(Loc(path, 1, 1), "", "no such file")]
    except (OSError, UnicodeDecodeError) as exc:
        return None, [Problem(Loc(path, 1, 1), "", f"cannot read the file: {exc}")]
    return parse_text(text, path)
