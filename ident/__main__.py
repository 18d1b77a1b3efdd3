"""``python -m ident``: the same as the ``ident`` console script."""

from ident.cli import main

raise SystemExit(main())
