"""One module per ``ego3rt`` subcommand (see :mod:`ego3rt.cli`)."""
