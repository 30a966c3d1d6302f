"""TickGc: no automatic collection during a run, the start-up heap frozen, and between ticks exactly the
collection CPython's own policy would have run — so cyclic garbage is still freed, only later."""

from __future__ import annotations

import gc
import weakref
from collections.abc import Iterator

import pytest

from rvc_bt.executive.gc_policy import TickGc


class _Node:
    def __init__(self) -> None:
        self.me = self  # a reference cycle: only the cyclic collector frees it


@pytest.fixture
def thresholds() -> Iterator[None]:
    saved = gc.get_threshold()
    try:
        yield
    finally:
        gc.set_threshold(*saved)


def test_a_run_disables_automatic_gc_and_freezes_the_heap_then_restores_both() -> None:
    assert gc.isenabled()
    with TickGc():
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_a_run_leaves_gc_off_when_it_was_off_before() -> None:
    gc.disable()
    try:
        with TickGc():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_cyclic_garbage_waits_for_after_command_and_is_freed_there() -> None:
    with TickGc() as policy:
        node = _Node()
        ref = weakref.ref(node)
        del node
        junk = [_Node() for _ in range(gc.get_threshold()[0] + 100)]  # past the young threshold
        del junk
        assert ref() is not None  # automatic collection did not run
        assert policy.after_command() is not None
        assert ref() is None
        assert sum(policy.collections) == 1


def test_nothing_is_collected_below_the_young_threshold() -> None:
    with TickGc() as policy:
        gc.collect(0)  # resets the young count
        assert policy.after_command() is None
        assert policy.collections == [0, 0, 0]


def test_the_generation_follows_cpythons_thresholds(thresholds: None) -> None:
    with TickGc() as policy:
        gc.set_threshold(10, 1, 1000)
        gc.collect(0)
        gc.collect(0)  # two young collections since the last middle one: over the middle threshold of 1
        _ = [_Node() for _ in range(50)]
        assert policy.after_command() == 1
        _ = [_Node() for _ in range(50)]
        assert policy.after_command() == 0  # the middle count was reset by the collection above


def test_after_command_outside_a_run_does_nothing() -> None:
    policy = TickGc()
    _ = [_Node() for _ in range(gc.get_threshold()[0] + 100)]
    assert policy.after_command() is None
