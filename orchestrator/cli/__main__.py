"""``python -m orchestrator.cli``: the same as the ``spacerobot`` command."""
import sys

from orchestrator.cli.main import main

sys.exit(main())
