"""``python -m bringup_scripts.cli``: the ``swarm`` command."""
import sys

from bringup_scripts.cli import main

sys.exit(main())
