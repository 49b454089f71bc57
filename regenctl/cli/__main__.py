"""``python -m regenctl.cli``: the ``regenctl`` command."""

import sys

from regenctl.cli import main

sys.exit(main())
