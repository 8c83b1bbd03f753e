"""``python -m trajopt.cli``: the ``trajopt`` command."""

import sys

from trajopt.cli import console

sys.exit(console())
