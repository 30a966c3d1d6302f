"""Entry-point discovery: a name two packages declare loads neither (the install order must not pick one)."""

from __future__ import annotations

from importlib import metadata
from typing import Any

import pytest

from rvc_bt.errors import UsageError
from rvc_bt.tree import registry as registry_module
from rvc_bt.tree.registry import Registry


def _points(*values: tuple[str, str]) -> Any:
    """A stand-in for `metadata.entry_points(group=...)`: the skills group holds `values` (name, target)."""
    def entry_points(group: str) -> list[metadata.EntryPoint]:
        if group != "rvc_bt.skills":
            return []
        return [metadata.EntryPoint(name, value, group) for name, value in values]
    return entry_points


def test_a_name_declared_by_two_packages_loads_neither_and_says_which(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry_module.metadata, "entry_points",
                        _points(("Hold", "rvc_bt.skills.hold:Hold"), ("Hold", "rvc_bt.skills.retract:Retract"),
                                ("Retract", "rvc_bt.skills.retract:Retract")))
    found = Registry.discover()
    assert not found.has("skill", "Hold")
    assert found.has("skill", "Retract")  # the others still load
    with pytest.raises(UsageError) as info:
        found.get("skill", "Hold")
    text = str(info.value)
    assert "rvc_bt.skills.hold:Hold" in text and "rvc_bt.skills.retract:Retract" in text
    assert "uninstall or rename all but one" in text


def test_one_target_found_twice_is_no_clash(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry_module.metadata, "entry_points",
                        _points(("Hold", "rvc_bt.skills.hold:Hold"), ("Hold", "rvc_bt.skills.hold:Hold")))
    found = Registry.discover()
    assert found.has("skill", "Hold") and not found.broken
