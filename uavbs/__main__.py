"""`python -m uavbs` is the `uavbs` command."""

import sys

from uavbs.tools.cli import main

sys.exit(main())
