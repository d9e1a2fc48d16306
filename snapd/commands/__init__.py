"""One module per ``snapd`` subcommand: ``configure(parser)`` and ``execute(args) -> int``."""
