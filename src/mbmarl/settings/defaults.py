"""Defaults that modules on several floors read, each written once here (this module imports
nothing, so the command line reads them while it builds its parser)."""

MAX_STEPS = 1000  # steps per episode (the paper's episode limit): every world and every run

# the behavior selector's steps between picks of a behavior (the paper's main setting),
# as ``mbmarl run --switch-interval`` shows it; algos/selector.py's SelectorConfig is to read
# it from here (pinned to it by tests/test_cli.py until then)
SWITCH_INTERVAL = 10
