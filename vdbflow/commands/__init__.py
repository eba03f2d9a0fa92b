"""One module per ``vdbflow`` subcommand (see :mod:`vdbflow.cli`)."""
