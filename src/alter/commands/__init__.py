"""Subcommands of the `alter` CLI, one module per area (see alter.cli.COMMAND_MODULES)."""
