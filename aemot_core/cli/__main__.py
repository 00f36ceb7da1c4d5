"""``python -m aemot_core.cli ...`` is the ``aemot`` command (for environments without the script)."""

from aemot_core.cli import main

raise SystemExit(main())
