"""``python -m trafficval``: the same as the ``trafficval`` command."""

import sys

from trafficval.cli import main

sys.exit(main())
