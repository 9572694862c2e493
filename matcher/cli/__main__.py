"""``python -m matcher.cli``: the matcher's sub-commands without the viewer's."""

import sys

from matcher.cli import main

sys.exit(main())
