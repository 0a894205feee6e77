"""``python -m mbmarl.cli``."""

import sys

from mbmarl.cli import main

sys.exit(main())
