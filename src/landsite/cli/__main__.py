"""``python -m landsite.cli``: the ``landsite`` command."""

import sys

from landsite.cli import main

sys.exit(main())
