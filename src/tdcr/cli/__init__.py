"""The `tdcr` command line: one front door, a subcommand module per area."""
