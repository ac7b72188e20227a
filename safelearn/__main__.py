"""``python -m safelearn``: the ``safelearn`` command."""

from .cli import main

raise SystemExit(main())
