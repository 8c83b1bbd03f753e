"""``python -m trajopt``: the ``trajopt`` command."""

import sys

from trajopt.cli import console

sys.exit(console())
