"""``python -m mbmarl.cli``."""

from mbmarl.cli import entry

entry()
