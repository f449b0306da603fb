"""`kestrel-bench NAME [FLAGS]`: one of the benchmarks, with its own flags (`kestrel-bench NAME
--help`)."""

import importlib
import sys

PROG = "kestrel-bench"
# the subcommand -> its room and what it measures
BENCHES = {
    "sitl": ("sitl", "the two-process SITL: lockstep real-time factor, start-up, CPU and memory, instances"),
    "evaluation": ("evaluation", "the plant alone, the lockstep at 250 Hz and 1 kHz, real time, campaign rates"),
    "gcs-flood": ("gcs_flood", "the ground-station links under a flood of 10 000 messages/s"),
}


def usage() -> str:
    width = max(map(len, BENCHES))
    return (f"usage: {PROG} {{{','.join(BENCHES)}}} [FLAGS]\n\n" + __doc__.split("\n\n")[0].replace("\n", " ") + "\n\n"
            + "\n".join(f"  {name:<{width}}  {what}" for name, (_, what) in BENCHES.items()))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in BENCHES:
        print(f"{PROG}: no benchmark {name!r}: one of {', '.join(BENCHES)}", file=sys.stderr)
        return 2
    # imported on demand: the SITL's benchmark needs no dask
    room = importlib.import_module(f".{BENCHES[name][0]}", __package__)
    return room.main(rest) or 0
