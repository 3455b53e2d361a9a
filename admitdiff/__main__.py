"""``python -m admitdiff``: the same as the ``admitdiff`` command."""

import sys

from admitdiff.cli import main

sys.exit(main())
