"""``python -m trajopt``: the ``trajopt`` command."""

import sys

from trajopt.cli import main

sys.exit(main())
