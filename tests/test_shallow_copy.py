"""sim/shallow_copy.py: the rig clone's copy is copy.copy's, for the simulator's plain objects."""

from __future__ import annotations

import copy

from sim.robot import SimRobot
from sim.shallow_copy import shallow_copy
from sim.truth import TruthMetrics


def test_shallow_copy_shares_every_value_and_rebinds_independently() -> None:
    robot = SimRobot()
    twin = shallow_copy(robot)
    assert type(twin) is SimRobot and twin is not robot
    reference = copy.copy(robot)
    assert twin.__dict__.keys() == reference.__dict__.keys()
    assert all(twin.__dict__[k] is v for k, v in reference.__dict__.items())  # the same objects, shared
    twin.last_command_seq = 99
    assert robot.last_command_seq == -1


def test_cloned_metrics_count_on_their_own() -> None:
    metrics = TruthMetrics()
    twin = metrics.clone()
    twin.counts["contact"] += 1
    twin.max_force_n = 1.0
    assert metrics.counts["contact"] == 0 and metrics.max_force_n == 0.0
    assert twin.counts["contact"] == 1 and type(twin) is TruthMetrics
