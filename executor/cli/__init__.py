"""The ``executor`` command line: options, one module per subcommand."""
