"""One module per `rvc-bt` subcommand, found by name so the CLI never needs editing to add one.

Each module defines `NAME`, `HELP`, `add_arguments(parser)` and `run(args) -> int` (the exit code).
"""
