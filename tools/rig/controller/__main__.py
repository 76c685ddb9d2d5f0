"""python -m tools.rig.controller: the controller's command line (cli.py)."""

import sys

from tools.rig.controller.cli import main

sys.exit(main())
