"""Validated `NodeSpec`s → py_trees behaviours, without devices (plug-ins get their context in `setup`).

Composites and decorators are py_trees' own classes; `guard` is our reactive `Guard`, `eternal_guard`
py_trees' `EternalGuard` over condition behaviours; skills and conditions are constructed as
`cls(name=node_name, params=validated_params)`.
"""

from __future__ import annotations

from collections.abc import Callable

import py_trees
from py_trees import decorators
from py_trees.behaviour import Behaviour
from py_trees.common import OneShotPolicy, ParallelPolicy

from rvc_bt.errors import TreeError
from rvc_bt.tree.clock_timeout import ClockTimeout
from rvc_bt.tree.guard import ConditionEternalGuard, Guard
from rvc_bt.tree.registry import Registry
from rvc_bt.tree.spec import (
    CompositeFields,
    NodeSpec,
    OneShotFields,
    ParallelFields,
    RepeatFields,
    RetryFields,
    TimeoutFields,
)

_MAPPERS: dict[str, Callable[..., Behaviour]] = {
    "inverter": decorators.Inverter,
    "success_is_failure": decorators.SuccessIsFailure,
    "success_is_running": decorators.SuccessIsRunning,
    "failure_is_success": decorators.FailureIsSuccess,
    "failure_is_running": decorators.FailureIsRunning,
    "running_is_failure": decorators.RunningIsFailure,
    "running_is_success": decorators.RunningIsSuccess,
}


def build(spec: NodeSpec, registry: Registry, nodes: dict[str, Behaviour]) -> Behaviour:
    """Build the behaviour for `spec` and its subtree, recording each in `nodes` by unique name."""
    behaviour = _build_one(spec, registry, nodes)
    nodes[spec.name] = behaviour
    return behaviour


def _build_one(spec: NodeSpec, registry: Registry, nodes: dict[str, Behaviour]) -> Behaviour:
    f = spec.fields
    if spec.kind in ("skill", "condition"):
        cls = registry.get(spec.kind, spec.type_name)
        try:
            return cls(name=spec.name, params=spec.params)
        except Exception as exc:  # a plug-in constructor is third-party code: name it
            raise TreeError(f"{spec.loc}: {spec.path}: {spec.kind} {spec.type_name} failed to construct: "
                            f"{type(exc).__name__}: {exc}") from exc
    if spec.kind in ("guard", "eternal_guard"):
        conditions = [build(c, registry, nodes) for c in spec.conditions]
        child = build(spec.children[0], registry, nodes)
        cls_guard = Guard if spec.kind == "guard" else ConditionEternalGuard
        return cls_guard(name=spec.name, conditions=conditions, child=child)
    children = [build(c, registry, nodes) for c in spec.children]
    if spec.kind in ("sequence", "selector"):
        assert isinstance(f, CompositeFields)
        composite = py_trees.composites.Sequence if spec.kind == "sequence" else py_trees.composites.Selector
        return composite(name=spec.name, memory=f.memory, children=children)
    if spec.kind == "parallel":
        assert isinstance(f, ParallelFields)
        policy: ParallelPolicy.Base
        if f.policy == "success_on_all":
            policy = ParallelPolicy.SuccessOnAll(synchronise=f.synchronise)
        elif f.policy == "success_on_one":
            policy = ParallelPolicy.SuccessOnOne()
        else:
            chosen = [c for c in children if c.name in (f.selected or [])]
            policy = ParallelPolicy.SuccessOnSelected(children=chosen, synchronise=f.synchronise)
        return py_trees.composites.Parallel(name=spec.name, policy=policy, children=children)
    (child,) = children
    if spec.kind == "timeout":
        assert isinstance(f, TimeoutFields)
        return ClockTimeout(name=spec.name, child=child, duration_s=f.duration_s)
    if spec.kind == "retry":
        assert isinstance(f, RetryFields)
        return decorators.Retry(name=spec.name, child=child, num_failures=f.num_failures)
    if spec.kind == "repeat":
        assert isinstance(f, RepeatFields)
        return decorators.Repeat(name=spec.name, child=child, num_success=f.num_success)
    if spec.kind == "one_shot":
        assert isinstance(f, OneShotFields)
        policy_os = (OneShotPolicy.ON_COMPLETION if f.policy == "on_completion"
                     else OneShotPolicy.ON_SUCCESSFUL_COMPLETION)
        return decorators.OneShot(name=spec.name, child=child, policy=policy_os)
    return _MAPPERS[spec.kind](name=spec.name, child=child)
