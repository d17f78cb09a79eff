"""Subcommands of ``executor``; each module is one command (see :mod:`executor.cli.main`)."""
