"""``python -m commands``: the ``blimp`` command."""

import sys

from commands import main

sys.exit(main())
