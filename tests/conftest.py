"""Shared fixtures: the simulated robot's description and model (tests may read sim/; rvc_bt may not), and
`nothing_starts` for the commands' bad-input checks."""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import structlog

from rvc_bt.model.description import RobotDescription
from rvc_bt.model.robot_model import RobotModel
from sim.robot_description import NeedleRobotSpec, acceleration_limits, build_urdf


@pytest.fixture(autouse=True)
def _no_logger_cache() -> None:
    structlog.configure(cache_logger_on_first_use=False)


@pytest.fixture(scope="session")
def robot_spec() -> NeedleRobotSpec:
    return NeedleRobotSpec()


@pytest.fixture(scope="session")
def robot_description(robot_spec: NeedleRobotSpec) -> RobotDescription:
    return RobotDescription(build_urdf(robot_spec), tuple(robot_spec.eye.trocar_m),
                            accel_limits=tuple(acceleration_limits(robot_spec)))


@pytest.fixture(scope="session")
def robot(robot_description: RobotDescription) -> RobotModel:
    return RobotModel(robot_description)


@pytest.fixture
def nothing_starts(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """Replace every entry that would start a trial, a simulator, a bench, an evaluation or a report with one
    that records the call and fails: a command refusing bad input must refuse before any of them.

    `run` installs its SIGINT/SIGTERM handlers in this process; they are put back afterwards.
    """
    import rvc_bt.bench.latency
    import rvc_bt.bench.mpc_bench
    import rvc_bt.bench.sim_bench
    import rvc_bt.bench.soak
    import rvc_bt.bench.trials
    import rvc_bt.datasets.puncture
    import rvc_bt.evaluation.contact_eval
    import rvc_bt.evaluation.tip_eval
    import rvc_bt.executive.session
    import rvc_bt.puncture.training
    import rvc_bt.report.build

    started: list[str] = []

    def refuse(name: str) -> Callable[..., Any]:
        def call(*_args: Any, **_kwargs: Any) -> Any:
            started.append(name)
            raise AssertionError(f"{name} started although the input was bad")
        return call

    for module, name in ((rvc_bt.executive.session, "run_trial"), (rvc_bt.bench.mpc_bench, "bench_mpc"),
                         (rvc_bt.bench.sim_bench, "bench_sim_runs"), (rvc_bt.bench.trials, "bench_trials"),
                         (rvc_bt.bench.latency, "bench_latency"), (rvc_bt.bench.soak, "soak"),
                         (rvc_bt.evaluation.tip_eval, "evaluate_tip"), (rvc_bt.report.build, "build_report"),
                         (rvc_bt.evaluation.contact_eval, "evaluate_contact"),
                         (rvc_bt.evaluation.contact_eval, "lowering_runs"),
                         (rvc_bt.datasets.puncture, "load_puncture_dataset"),
                         (rvc_bt.datasets.puncture, "generate_puncture_dataset"),
                         (rvc_bt.puncture.training, "train_and_save")):
        monkeypatch.setattr(module, name, refuse(name))
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield started
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
