"""``python -m lkbench.cli``: the ``lkbench`` command."""

import sys

from lkbench.cli import main

sys.exit(main())
