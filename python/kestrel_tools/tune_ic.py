"""Random search over controller gains on the thesis's initial-condition study (the way the
default PID gains and LQR weights were found). Prints every improvement of the worst settling
time relative to its requirement (< 1 passes all).

Usage: cargo build --release -p firmware-sim --example initial_condition
       kestrel-tune-ic pid|lqr [SAMPLES] [SEED]

The example is found as kestrel_tools.binaries says (KESTREL_BIN_DIR/examples/, the checkout's
target/release/examples/).
"""

import random
import re
import subprocess
import sys

from . import binaries

EXAMPLE = "examples/initial_condition"
PROG = "kestrel-tune-ic"

SPACES = {
    "lqr": lambda r: {
        "KES_CTRL": 1, "KES_LQR_Q_POS": 10 ** r.uniform(0, 2.3), "KES_LQR_Q_VEL": 10 ** r.uniform(-1, 1.5),
        "KES_LQR_Q_ANG": 10 ** r.uniform(0, 2.5), "KES_LQR_Q_RATE": 10 ** r.uniform(-1.1, 1), "KES_LQR_Q_INT": 10 ** r.uniform(-1, 2),
        "KES_LQR_R_THR": 10 ** r.uniform(-1, 1), "KES_LQR_R_TRQ": 10 ** r.uniform(0.5, 3), "KES_LQR_R_YAW": 10 ** r.uniform(1.5, 4),
    },
    "pid": lambda r: {
        "KES_CTRL": 0, "MPC_XY_P": r.uniform(0.8, 3), "MPC_XY_VEL_P_ACC": r.uniform(2, 8), "MPC_XY_VEL_I_ACC": r.uniform(0, 2),
        "MPC_XY_VEL_D_ACC": r.uniform(0, 0.5), "MPC_Z_P": r.uniform(1, 4), "MPC_Z_VEL_P_ACC": r.uniform(3, 10),
        "MC_ROLL_P": r.uniform(4, 12), "MC_PITCH_P": r.uniform(4, 12), "MC_YAW_P": r.uniform(2, 6), "MPC_TILTMAX_AIR": r.uniform(30, 60),
    },
}
# requirement per state: half the thesis's settling times
LIMITS = {
    "lqr": {"x": 2.0, "y": 2.0, "z": 4.5, "roll": 2.5, "pitch": 2.5, "yaw": 2.5},
    "pid": {"x": 4.0, "y": 4.0, "z": 5.0, "roll": 2.5, "pitch": 2.5, "yaw": 2.5},
}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in SPACES:
        print(__doc__.split("\n\n")[0] + "\n\nusage: " + PROG + " pid|lqr [SAMPLES] [SEED]",
              file=sys.stdout if argv[:1] in (["-h"], ["--help"]) else sys.stderr)
        return 0 if argv[:1] in (["-h"], ["--help"]) else 2
    kind = argv[0]
    samples = int(argv[1]) if len(argv) > 1 else 500
    r = random.Random(int(argv[2]) if len(argv) > 2 else 1)
    try:
        example = binaries.find(EXAMPLE)
    except binaries.BinaryNotFound as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 2
    best = float("inf")
    for _ in range(samples):
        params = SPACES[kind](r)
        args = [f"{k}={v:.4g}" for k, v in params.items()]
        out = subprocess.run([example, *args], capture_output=True, text=True).stdout
        times = {k: float(v) for k, v in re.findall(r"(x|y|z|roll|pitch|yaw) ([0-9.]+)", out)}
        if len(times) < 6:
            continue
        score = max(times[k] / LIMITS[kind][k] for k in times)
        if score < best:
            best = score
            print(f"{score:.3f} {' '.join(args)} :: {out.strip()}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
