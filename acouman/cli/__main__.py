"""``python -m acouman.cli``: the ``acouman`` command."""

import sys

from . import main

sys.exit(main())
