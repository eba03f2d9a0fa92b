"""``python -m vdbflow.cli``: the ``vdbflow`` command."""

import sys

from . import main

sys.exit(main())
