"""``python -m eddy_cli`` runs the ``eddy-gym`` command."""

import sys

from eddy_cli.main import main

sys.exit(main())
