"""`python -m kestrel_tools.evaluation ...`: the same as `kestrel-evaluate`."""

import sys

from .cli import main

sys.exit(main())
