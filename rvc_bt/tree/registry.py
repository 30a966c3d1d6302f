"""Plug-in discovery: skills and conditions by registered name, from entry points or registered in code.

Entry-point groups are `rvc_bt.skills` and `rvc_bt.conditions` (a third-party package adds a node by
declaring one, without touching this repository). A plug-in that fails to import does not break the
others: the failure is kept in `broken` and reported when a tree uses that name and by `rvc-bt plugins`.
A name that two entry points declare (a package reusing `Hold` or `Retract`) loads neither: `broken` says
which, so the choice never depends on the install order.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from importlib import metadata

from rvc_bt.errors import UsageError
from rvc_bt.plugins.base import Condition, Plugin, Skill

KINDS: dict[str, str] = {"skill": "rvc_bt.skills", "condition": "rvc_bt.conditions"}
_BASES: dict[str, type] = {"skill": Skill, "condition": Condition}


@dataclass(frozen=True)
class BrokenPlugin:
    """An entry point that could not be loaded, with the reason (shown when a tree names it)."""

    kind: str
    name: str
    target: str
    error: str


def closest(word: str, candidates: list[str] | tuple[str, ...] | set[str], n: int = 3) -> list[str]:
    """The nearest spellings of `word` among `candidates` (difflib), best first; case-insensitive."""
    by_lower: dict[str, str] = {c.lower(): c for c in candidates}
    return [by_lower[m] for m in difflib.get_close_matches(word.lower(), list(by_lower), n=n, cutoff=0.6)]


def did_you_mean(word: str, candidates: list[str] | tuple[str, ...] | set[str]) -> str:
    """A "; did you mean 'x'?" suffix, or "" when nothing is close."""
    near = closest(word, candidates)
    if not near:
        return ""
    return "; did you mean " + " or ".join(repr(m) for m in near) + "?"


class Registry:
    """Skill and condition classes by kind and registered name."""

    def __init__(self) -> None:
        self._classes: dict[str, dict[str, type[Plugin]]] = {kind: {} for kind in KINDS}
        self._origin: dict[tuple[str, str], str] = {}
        self.broken: dict[tuple[str, str], BrokenPlugin] = {}

    @classmethod
    def discover(cls) -> Registry:
        """Load every entry point of the `rvc_bt.skills` and `rvc_bt.conditions` groups (never raises)."""
        registry = cls()
        for kind, group in KINDS.items():
            offered: dict[str, list[str]] = {}  # name -> every distinct "target (dist version)" declaring it
            for ep in metadata.entry_points(group=group):
                dist = getattr(ep, "dist", None)
                origin = f"{ep.value} ({dist.name} {dist.version})" if dist else ep.value
                if origin not in offered.setdefault(ep.name, []):
                    offered[ep.name].append(origin)
                try:
                    loaded = ep.load()
                    registry.register(kind, ep.name, loaded)
                except Exception as exc:  # a third-party import error must not hide the other plug-ins
                    registry.broken[(kind, ep.name)] = BrokenPlugin(kind, ep.name, ep.value,
                                                                    f"{type(exc).__name__}: {exc}")
                    continue
                registry._origin[(kind, ep.name)] = origin
            for name, origins in offered.items():
                if len({o.split(" (")[0] for o in origins}) > 1:
                    registry._refuse_ambiguous(kind, name, origins)
        return registry

    def _refuse_ambiguous(self, kind: str, name: str, origins: list[str]) -> None:
        """Two packages declare one name: which one a tree gets would depend on the install order (a package
        could replace `Retract` in the abort policy unseen), so the name loads neither and says why."""
        self._classes[kind].pop(name, None)
        self._origin.pop((kind, name), None)
        self.broken[(kind, name)] = BrokenPlugin(
            kind, name, " and ".join(origins),
            f"declared by {len(origins)} entry points ({'; '.join(origins)}): uninstall or rename all but one")

    def register(self, kind: str, name: str, cls: type[Plugin]) -> None:
        """Register `cls` as the `kind` ("skill"/"condition") named `name`; UsageError on a wrong class."""
        if kind not in KINDS:
            raise UsageError(f"plug-in kind {kind!r}: expected one of {', '.join(KINDS)}")
        base = _BASES[kind]
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise UsageError(f"{kind} {name!r}: {cls!r} is not a subclass of {base.__module__}.{base.__name__}")
        self._classes[kind][name] = cls
        self._origin.setdefault((kind, name), f"{cls.__module__}:{cls.__qualname__}")
        self.broken.pop((kind, name), None)

    def get(self, kind: str, name: str) -> type[Plugin]:
        """The class registered as `kind` `name`; UsageError with the nearest names (or the import error)."""
        if kind not in KINDS:
            raise UsageError(f"plug-in kind {kind!r}: expected one of {', '.join(KINDS)}")
        try:
            return self._classes[kind][name]
        except KeyError:
            pass  # not registered: the error below names the nearest registered names
        broken = self.broken.get((kind, name))
        if broken is not None:
            raise UsageError(f"{kind} {name!r} is installed ({broken.target}) but failed to load: {broken.error}")
        known = self.names(kind)
        hint = did_you_mean(name, known) or (f"; installed: {', '.join(known)}" if known else
                                              f"; no {kind}s are installed")
        raise UsageError(f"unknown {kind} {name!r}{hint}")

    def has(self, kind: str, name: str) -> bool:
        """Whether `name` is a loadable `kind`."""
        return name in self._classes.get(kind, {})

    def names(self, kind: str) -> list[str]:
        """Registered names of `kind`, sorted."""
        return sorted(self._classes[kind])

    def origin(self, kind: str, name: str) -> str:
        """Where the class came from: entry point target and distribution, or module:qualname."""
        return self._origin.get((kind, name), "")
