"""``python -m wfrecon.cli``: the `wfrecon` command."""

import sys

from . import main

sys.exit(main())
