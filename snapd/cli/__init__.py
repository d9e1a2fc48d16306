"""The ``snapd`` command line: ``main`` dispatches to one module per subcommand here, each with
``configure(parser)`` and ``execute(args) -> int``."""
