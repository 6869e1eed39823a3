"""``python -m server.cli``: the ``milr`` command."""

import sys

from server.cli import main

sys.exit(main())
