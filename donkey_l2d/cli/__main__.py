"""``python -m donkey_l2d.cli``: the same as ``donkey-l2d`` (and ``python -m donkey_l2d``)."""

import sys

from . import main

sys.exit(main())
