"""`python -m kestrel_tools.bench NAME ...`: the same as `kestrel-bench`."""

import sys

from .cli import main

sys.exit(main())
