"""The `rvc-bt` command line: parses arguments, configures logging, dispatches to rvc_bt.commands.*.

Exit codes (docs/design.md): 0 success, 1 the procedure or evaluation failed, 2 bad usage or bad input.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import re
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import Any

from rvc_bt import __version__, commands
from rvc_bt.errors import RvcError, UsageError
from rvc_bt.log import configure_logging
from rvc_bt.opencv_threads import limit_opencv_threads

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

# Order in `--help`; modules not listed here still load, after these.
_ORDER = ("run", "validate", "show", "plugins", "sim", "watch", "console", "estop", "calibrate",
          "calibrate-contact", "dataset", "train", "eval", "bench", "report", "replay")


# argparse takes "-5" and "-0.5" as values but "-5,0.3" (a list: --motion, --goal) as an unknown option,
# which reads "expected one argument"; with this, the flag's own check names what is wrong with the value.
NEGATIVE_VALUE = re.compile(r"^-\.?\d[\d.,eE+-]*$")


def take_negative_values(parser: argparse.ArgumentParser) -> None:
    """Let `parser` read a value that starts with a minus sign and a digit (a number or a list of them)."""
    parser._negative_number_matcher = NEGATIVE_VALUE


class _Parser(argparse.ArgumentParser):
    """argparse that exits with code 2 and our message style on bad usage (and takes negative values)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        take_negative_values(self)

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def _command_modules() -> list[ModuleType]:
    mods = [importlib.import_module(f"rvc_bt.commands.{info.name}")
            for info in pkgutil.iter_modules(commands.__path__) if not info.name.startswith("_")]
    rank = {name: i for i, name in enumerate(_ORDER)}
    return sorted(mods, key=lambda m: rank.get(m.NAME, len(rank)))


def build_parser() -> argparse.ArgumentParser:
    """The full parser with every subcommand's arguments."""
    parser = _Parser(prog="rvc-bt", description="Behaviour-tree executive for autonomous retinal vein cannulation.")
    parser.add_argument("--version", action="version", version=f"rvc-bt {__version__}")
    parser.add_argument("--log-format", choices=("auto", "console", "json"), default="auto",
                        help="log lines: console on a TTY, JSON lines otherwise (default auto)")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default="info")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module in _command_modules():
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    configure_logging(args.log_format, args.log_level)
    limit_opencv_threads()  # before any command loads OpenCV (rvc_bt.opencv_threads)
    try:
        return int(args._run(args))
    except UsageError as exc:
        sys.stderr.write(f"rvc-bt {args.command}: error: {exc}\n")
        return EXIT_USAGE
    except RvcError as exc:
        sys.stderr.write(f"rvc-bt {args.command}: {exc}\n")
        return EXIT_FAILED
    except KeyboardInterrupt:
        sys.stderr.write(f"rvc-bt {args.command}: interrupted\n")
        return EXIT_FAILED
    except BrokenPipeError:  # `rvc-bt show ... | head`: the reader left; stop quietly, as a shell tool does
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the exit's own flush of stdout does not raise again
        return EXIT_FAILED


if __name__ == "__main__":
    raise SystemExit(main())
