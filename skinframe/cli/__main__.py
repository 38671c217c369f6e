"""``python -m skinframe.cli``: the ``skinframe`` command."""

import sys

from .main import main

sys.exit(main())
