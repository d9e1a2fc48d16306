"""``python -m snapd.cli ...``: the ``snapd`` command."""

from snapd.cli.main import main

raise SystemExit(main())
