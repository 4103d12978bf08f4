"""Subcommands of the ``aero-sysid`` command line, one module per command.

Each module defines ``add_arguments(parser)`` and ``run(args) -> int``; its one-line help text
lives in :data:`aero_sysid.cli.COMMANDS`.
"""
