"""`python -m kestrel_tools.mission PLAN ...`: the same as `kestrel-mission`."""

import sys

from .cli import main

sys.exit(main())
