"""``python -m mdd_core`` is the ``mdd`` command."""

import sys

from mdd_core.cli import main

if __name__ == "__main__":
    sys.exit(main())
