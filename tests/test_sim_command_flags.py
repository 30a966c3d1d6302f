"""`rvc-bt sim` hands every flag it accepts over to `python -m sim` (it execs it with `sim_argv`)."""

from __future__ import annotations

import argparse

from rvc_bt.commands.sim import add_arguments, sim_argv


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    parser.add_argument("--log-format", default=None)
    parser.add_argument("--log-level", default=None)
    add_arguments(parser)
    return parser


def test_every_flag_reaches_the_simulator_process() -> None:
    given = ["--seed", "7", "--realtime", "--motion", "50,0.3", "--no-render", "--exit-with-parent",
             "--listen", "tcp/127.0.0.1:7501", "--connect", "tcp/127.0.0.1:7502", "--zenoh-config", "z.json5",
             "--ns", "lab2", "--log-format", "json", "--log-level", "debug"]
    args = _parser().parse_args(given)
    handed = _parser().parse_args(sim_argv(args))
    assert vars(handed) == vars(args)
    # and no flag of the command is left out of that comparison: every destination was set away from its default
    defaults = vars(_parser().parse_args([]))
    assert all(vars(args)[name] != default for name, default in defaults.items())


def test_defaults_stay_defaults() -> None:
    args = _parser().parse_args([])
    handed = _parser().parse_args(sim_argv(args))
    assert {k: v for k, v in vars(handed).items() if k not in ("log_format", "log_level")} == \
        {k: v for k, v in vars(args).items() if k not in ("log_format", "log_level")}
