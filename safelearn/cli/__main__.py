"""``python -m safelearn.cli``: the ``safelearn`` command."""

from . import main

raise SystemExit(main())
