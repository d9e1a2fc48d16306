"""``python -m snapd ...``: the ``snapd`` command, for a checkout without the console script."""

from snapd.cli.main import main

raise SystemExit(main())
