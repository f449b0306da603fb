"""Kestrel's Python tools in one package: the test harness (harness), the mission runner
(mission: `kestrel-mission`), the thesis's evaluation (evaluation: `kestrel-evaluate`), the
benchmarks (bench: `kestrel-bench`), the host's /proc readings (host), the gain search
(tune_ic: `kestrel-tune-ic`), and where the built binaries are (binaries)."""

import os

# pymavlink speaks MAVLink 1 unless told otherwise, and reads this when it is first imported:
# set here, before any room of the package imports it
os.environ.setdefault("MAVLINK20", "1")

__version__ = "0.1.0"
