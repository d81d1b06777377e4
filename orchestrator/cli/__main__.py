"""``python -m orchestrator.cli``: the same as the ``spacerobot`` command."""
import sys

from orchestrator.cli.main import console

sys.exit(console())
