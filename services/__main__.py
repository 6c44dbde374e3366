"""``python -m services ...`` is the ``adhesion`` command (how `up` and the tests start services)."""

import sys

from services.commands.cli import main

sys.exit(main())
