"""``python -m testbed`` is the ``dpi-testbed`` command."""

import sys

from testbed.cli import main

sys.exit(main())
