"""Measuring a flown plan from the plant's truth log: the cross-track of each leg from its planned
segment, each corner's time at the truth's nearest approach (attached), and the report's picture
(the track over the plan, top view, and the altitude profile)."""

import math

from ..geodesy import ne_between
from .planfile import DO_JUMP, LAND, PLANT_HOME, POLY_IN, POSITIONAL, RETURN, TAKEOFF, WAYPOINT, legs_ne


def load_truth(path):
    import numpy as np
    data = np.genfromtxt(path, delimiter=",", names=True)
    return data


def seg_dist(p, a, b):
    import numpy as np
    a, b = np.asarray(a), np.asarray(b)
    d = b - a
    s = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * d), axis=1)


# attached, a MISSION_ITEM_REACHED leaves the autopilot's links thread when that thread runs: at
# --speed max (about 200x, both processes and all their threads on one CPU) a few ms of wall time
# late are a second or more of simulated time, and its arrival only bounds the reach
REACH_SLACK_S = 2.0


def nearest_approach(plan, reached, truth, home=PLANT_HOME, slack_s=REACH_SLACK_S):
    """Each corner's time (a waypoint flown through onto the next positional item) moved to
    where the truth came nearest it (horizontally) within slack_s of the time its
    MISSION_ITEM_REACHED gave, as the autopilot reckons a corner reached where its reference
    comes nearest. A late corner would lengthen the leg before it into the next one; the other
    items keep their times (a late stop only adds samples at rest on its point). Returns the
    list and the largest move, s."""
    import numpy as np
    ne = legs_ne(plan, home)
    t = truth["time_s"]
    xy = np.column_stack([truth["x_m"], truth["y_m"]])
    items = plan["items"]

    def flown_through(k):
        # as the autopilot flies it: a waypoint without a hold time whose next item in the plan,
        # past DO items other than DO_JUMP, is a waypoint
        after = next((it["command"] for it in items[k + 1:]
                      if it["command"] in POSITIONAL or it["command"] in (DO_JUMP, RETURN)), None)
        return items[k]["command"] == WAYPOINT and not items[k]["p"][0] and after == WAYPOINT

    corners = {k for k in range(len(items)) if ne[k] is not None and flown_through(k)}
    out, moved = [], 0.0
    for seq, ts in reached:
        m = (t >= ts - slack_s) & (t <= ts + slack_s) if seq in corners else None
        if m is None or not m.any():
            out.append((seq, ts))
            continue
        d = np.hypot(xy[m, 0] - ne[seq][0], xy[m, 1] - ne[seq][1])
        near = float(t[m][int(np.argmin(d))])
        moved = max(moved, abs(near - ts))
        out.append((seq, near))
    return out, round(moved, 3)


def measure(plan, rep, truth, home=PLANT_HOME):
    """Cross-track per leg: between reaching item a and reaching the next positional item b, the
    horizontal distance of the truth (north/east metres from `home`) from the segment a-b
    (repeated legs of a DO_JUMP pooled)."""
    import numpy as np
    ne = legs_ne(plan, home)
    t = truth["time_s"]
    xy = np.column_stack([truth["x_m"], truth["y_m"]])
    where = {}
    for seq, ts in rep["reached"]:  # where each item was (TAKEOFF / LAND with NaN: the truth there)
        if ne[seq] is None and plan["items"][seq]["command"] in (TAKEOFF, LAND):
            k = min(np.searchsorted(t, ts), len(t) - 1)
            where[seq] = tuple(xy[k])
    pos = lambda s: ne[s] if ne[s] is not None else where.get(s)
    nav = [(s, ts) for s, ts in rep["reached"] if pos(s) is not None]
    legs = {}
    for (sa, ta), (sb, tb) in zip(nav, nav[1:]):
        a, b = pos(sa), pos(sb)
        if math.dist(a, b) < 1.0:
            continue  # vertical (takeoff, landing) or a hold in place
        m = (t >= ta) & (t <= tb)
        if not m.any():
            continue
        d = seg_dist(xy[m], a, b)
        leg = legs.setdefault(f"{sa}->{sb}", dict(start=[round(v, 3) for v in a], end=[round(v, 3) for v in b], d=[]))
        leg["d"].extend(d.tolist())
    out = {}
    for k, leg in legs.items():
        d = np.asarray(leg.pop("d"))
        out[k] = dict(leg, max_m=round(float(d.max()), 3), rms_m=round(float(np.sqrt((d * d).mean())), 3), samples=len(d))
    return out


def plot(plan, rep, truth, png, home=PLANT_HOME, label="flown (truth)"):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ne = legs_ne(plan, home)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.5))
    ax.plot(truth["y_m"], truth["x_m"], lw=1.0, label=label)
    pts = [(k, p) for k, p in enumerate(ne) if p is not None]
    if pts:
        ax.plot([p[1] for _, p in pts], [p[0] for _, p in pts], "o--", color="C3", ms=5, lw=0.8, label="plan")
        for k, p in pts:
            ax.annotate(str(k), (p[1], p[0]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    poly = [ne_between(home[0], home[1], i["lat"], i["lon"]) for i in plan["fence"] if i["command"] == POLY_IN]
    if poly:
        poly.append(poly[0])
        ax.plot([p[1] for p in poly], [p[0] for p in poly], color="C2", lw=1.0, label="fence (inclusion)")
    ax.plot([0], [0], "k^", label="home")
    ax.set_xlabel("east (m)"), ax.set_ylabel("north (m)"), ax.set_aspect("equal", "datalim")
    ax.set_title("top view"), ax.legend(fontsize=8), ax.grid(alpha=0.3)
    bx.plot(truth["time_s"], -truth["z_m"], lw=1.0)
    for seq, ts in rep.get("reached", []):
        bx.axvline(ts, color="0.8", lw=0.6)
    bx.set_xlabel("simulated time (s)"), bx.set_ylabel("altitude above home (m)"), bx.set_title("altitude profile")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
