"""Markdown tables and matplotlib plots from flight results (dicts from flight.fly)."""

import math
import statistics
from pathlib import Path

from . import thesis
from .metrics import AXES, is_stable

AXIS_LABEL = {"x": "X (m)", "y": "Y (m)", "z": "Z (m, NED)", "roll": "φ (rad)", "pitch": "θ (rad)", "yaw": "ψ (rad)"}
CONTROLLER = {"pid": "PID cascade", "lqr": "LQ-servo"}
COLOR = {"pid": "tab:blue", "lqr": "tab:red"}
HALF = 0.5  # the bar: under half the thesis's time


def fmt_s(v):
    return "not settled" if v is None or (isinstance(v, float) and math.isinf(v)) else f"{v:.2f}"


def ratio_text(t, ref):
    """'0.42× (−58 %) ✓' against the thesis's time; ✓ under half of it."""
    if ref is None or t is None:
        return "–"
    if math.isinf(t):
        return "∞ ✗"
    r = t / ref
    return f"{r:.2f}× ({(r - 1) * 100:+.0f} %) {'✓' if r < HALF else '✗'}"


def find(results, **kw):
    return [r for r in results if r.get("ok") and all(r.get(k) == v for k, v in kw.items())]


def one(results, **kw):
    rs = find(results, **kw)
    return rs[0] if rs else None


def response_table(results, scenario, source):
    """Per controller and axis: thesis time, settling (strict and noise-aware), ratio, overshoot,
    RMS, max, effort; then saturation and tilt per controller."""
    lines = ["| controller | axis | thesis | t_s 2 % (s) | × thesis | t_s noise-aware (s) [band] | × thesis | "
             "overshoot | RMS | max | effort RMS |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    foot = []
    for c in ("pid", "lqr"):
        r = one(results, scenario=scenario, controller=c, source=source, study="")
        if r is None:
            lines.append(f"| {CONTROLLER[c]} | – | | flight failed or missing | | | | | | | |")
            continue
        ref, _ = thesis.reference(scenario, c)
        for a in AXES:
            m = r["axes"][a]
            unit = "rad" if a in ("roll", "pitch", "yaw") else "m"
            eff_unit = "N·m" if unit == "rad" else "N"
            lines.append(
                f"| {CONTROLLER[c]} | {a} | {ref.get(a) if ref.get(a) is not None else '–'} | "
                f"{fmt_s(m['settling_strict_s'])} | {ratio_text(m['settling_strict_s'], ref.get(a))} | "
                f"{fmt_s(m['settling_s'])} [{m['band']:.3g}] | {ratio_text(m['settling_s'], ref.get(a))} | "
                f"{m['overshoot_pct']:.0f} % | {m['rms']:.3g} {unit} | {m['max']:.3g} {unit} | {m['effort_rms']:.3g} {eff_unit} |")
        foot.append(f"{CONTROLLER[c]}: {r['run']['saturation_s']:.2f} s in motor saturation, peak tilt "
                    f"{r['run']['max_tilt_deg']:.0f}°{', touched the ground' if r['run']['crashed'] else ''}")
    return "\n".join(lines) + "\n\n" + "; ".join(foot) + ".\n"


def verdict(results, scenario, source="truth", key="settling_strict_s"):
    """(worst ratio to the thesis over axes and controllers, axis, controller) or None."""
    worst = None
    for c in ("pid", "lqr"):
        r = one(results, scenario=scenario, controller=c, source=source, study="")
        if r is None:
            return (math.inf, "flight failed", c)
        ref, _ = thesis.reference(scenario, c)
        for a in AXES:
            if ref.get(a) is None:
                continue
            v = r["axes"][a][key] / ref[a]
            if worst is None or v > worst[0]:
                worst = (v, a, c)
    return worst


def hold_table(results):
    lines = ["| controller | source | horizontal RMS from the takeoff point | spread about its mean | max | vertical RMS | "
             "mean offset N/E | wind RMS | ≤ 0.5 m |", "|---|---|---|---|---|---|---|---|---|"]
    for src in ("truth", "estimator"):
        for c in ("pid", "lqr"):
            r = one(results, scenario="S4", controller=c, source=src, study="")
            if r is None:
                lines.append(f"| {CONTROLLER[c]} | {src} | failed | | | | | | ✗ |")
                continue
            h = r["hold"]
            lines.append(f"| {CONTROLLER[c]} | {src} | {h['horizontal_rms']:.3f} m | {h['spread_rms']:.3f} m | "
                         f"{h['horizontal_max']:.3f} m | {h['vertical_rms']:.3f} m | {h['mean_offset'][0]:+.2f} / "
                         f"{h['mean_offset'][1]:+.2f} m | {h['wind_rms']:.2f} m/s | "
                         f"{'✓' if h['horizontal_rms'] <= 0.5 else '✗'} |")
    return "\n".join(lines) + "\n"


def flight_table(results):
    lines = ["| controller | source | 95 % of 10 m after the ACK | overshoot | hover RMS horizontal / vertical | "
             "touchdown | landed from the takeoff point |", "|---|---|---|---|---|---|---|"]
    for src in ("truth", "estimator"):
        for c in ("pid", "lqr"):
            r = one(results, scenario="S5", controller=c, source=src, study="")
            if r is None:
                lines.append(f"| {CONTROLLER[c]} | {src} | failed | | | | |")
                continue
            f = r["flight"]
            lines.append(f"| {CONTROLLER[c]} | {src} | {f['t95_s']:.2f} s | {f['overshoot_m']:.3f} m | "
                         f"{f['hover_horizontal_rms']:.3f} / {f['hover_vertical_rms']:.3f} m | {f['touchdown_mps']:.2f} m/s | "
                         f"{f['landing_distance_m']:.2f} m |")
    return "\n".join(lines) + "\n"


def mission_table(results, scenario="S6"):
    """Per controller and source: corners reached, cross-track maximum / RMS of each leg (from
    truth), the duration from arming to the disarm, the peak speed and height error over the
    legs, the charge drawn."""
    rows = [r for src in ("truth", "estimator") for c in ("pid", "lqr")
            for r in [one(results, scenario=scenario, controller=c, source=src, study="")] if r]
    legs = sorted({k for r in rows for k in r["mission"]["legs"]}, key=lambda k: int(k.split("->")[0]))
    lines = ["| controller | source | corners reached | " + " | ".join(f"leg {k} max / RMS" for k in legs)
             + " | duration (arm to disarm) | peak speed | height RMS on the legs | energy |",
             "|---|---|---|" + "---|" * len(legs) + "---|---|---|---|"]
    for src in ("truth", "estimator"):
        for c in ("pid", "lqr"):
            r = one(results, scenario=scenario, controller=c, source=src, study="")
            if r is None:
                lines.append(f"| {CONTROLLER[c]} | {src} | failed |" + " |" * (len(legs) + 4))
                continue
            m = r["mission"]
            cells = [f"{m['legs'][k]['max_m']:.2f} / {m['legs'][k]['rms_m']:.2f} m" if k in m["legs"] else "–"
                     for k in legs]
            energy = f"{m['mAh']:.0f} mAh" + (f" ({m['Wh']:.2f} Wh)" if math.isfinite(m["Wh"]) else "")
            lines.append(f"| {CONTROLLER[c]} | {src} | {m['corners_reached']}/{m['corners']} | " + " | ".join(cells)
                         + f" | {m['duration_s']:.1f} s | {m['peak_speed_mps']:.2f} m/s | {m['height_rms_m']:.3f} m | "
                         f"{energy} |")
    return "\n".join(lines) + "\n"


def worst_settling(r, key="settling_s"):
    return max(r["axes"][a][key] for a in AXES)


def stable(r):
    """A flight that ended hovering (metrics.is_stable: never on the ground nor terminated, every
    axis over the last 10 s within 0.5 m / 0.2 rad of the hover point held before the event)."""
    return bool(r.get("ok")) and is_stable(r["axes"], r["run"], r.get("statustexts", ()))


def mismatch_table(results):
    """S7: per corner, each flight (S1 on truth, S2 on each source, each controller): stable or
    not, the worst axis's noise-aware settling time and its change from the nominal plant's,
    the peak tilt."""
    s7 = [r for r in results if r.get("study") == "S7"]
    labels = sorted({r["mismatch_label"] for r in s7})
    cols = sorted({(r["scenario"], r["source"], r["controller"]) for r in s7},
                  key=lambda k: (k[0], k[1] != "truth", k[2]))
    head = "| plant vs model | " + " | ".join(f"{sc} {CONTROLLER[c]}, {src}" for sc, src, c in cols) + " |"
    lines = [head, "|---|" + "---|" * len(cols)]
    for lab in labels:
        cells = []
        for sc, src, c in cols:
            r = next((x for x in s7 if x["mismatch_label"] == lab and (x["scenario"], x["source"], x["controller"])
                      == (sc, src, c)), None)
            nominal = one(results, scenario=sc, controller=c, source=src, study="")
            if r is None or not r.get("ok"):
                cells.append("flight failed")
                continue
            w = worst_settling(r)
            d = (f" ({w - worst_settling(nominal):+.2f})" if nominal and math.isfinite(w)
                 and math.isfinite(worst_settling(nominal)) else "")
            why = ""
            if not stable(r):
                term = [t for t in r.get("statustexts", []) if "termination" in t.lower()]
                why = f" ({term[0]})" if term else ""
            ts = f"t_s {fmt_s(w)} s{d}" if math.isfinite(w) else "t_s not settled"
            cells.append(f"{'stable' if stable(r) else '**not stable**'}{why}: {ts}, tilt {r['run']['max_tilt_deg']:.0f}°")
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# --- plots -------------------------------------------------------------------------------------

def _mpl():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3})
    return plt


def response_plot(results, scenario, source, markers, path, span=(-2.0, 20.0)):
    """The thesis's figure style: one panel per state, PID and LQ-servo overlaid, the event
    marked, the 2 % band shaded about the hover point."""
    plt = _mpl()
    fig, axes = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
    for i, a in enumerate(AXES):
        ax = axes[i % 3][i // 3]
        for c in ("pid", "lqr"):
            r = one(results, scenario=scenario, controller=c, source=source, study="")
            if r is None:
                continue
            s = r["series"]
            m = r["axes"][a]
            t = s["t"]
            sel = [k for k, tt in enumerate(t) if span[0] <= tt <= span[1]]
            ax.plot([t[k] for k in sel], [s[a][k] for k in sel], color=COLOR[c], lw=1.2,
                    label=f"{CONTROLLER[c]} (t_s 2 % {fmt_s(m['settling_strict_s'])}, noise-aware {fmt_s(m['settling_s'])} s)")
            ax.axhspan(m["target"] - m["band_strict"], m["target"] + m["band_strict"], color=COLOR[c], alpha=0.08)
        for mk in markers:
            t0 = mk.time - (markers[0].time if markers else 0)
            if mk.duration:
                ax.axvspan(t0, t0 + mk.duration, color="orange", alpha=0.3)
            ax.axvline(t0, color="orange", ls="--", lw=1)
        ax.set_ylabel(AXIS_LABEL[a])
        ax.legend(loc="best", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel(f"time from the {markers[0].label if markers else 'event'} (s)")
    fig.suptitle(f"{scenario} on {'ground truth' if source == 'truth' else 'the estimator'}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def hold_plot(results, path):
    plt = _mpl()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for src, ls in (("truth", ":"), ("estimator", "-")):
        for c in ("pid", "lqr"):
            r = one(results, scenario="S4", controller=c, source=src, study="")
            if r is None:
                continue
            s = r["series"]
            sel = [k for k, t in enumerate(s["t"]) if t >= 0]
            t = [s["t"][k] for k in sel]
            lab = f"{CONTROLLER[c]}, {src} ({r['hold']['horizontal_rms']:.2f} m RMS)"
            axes[0].plot([s["x"][k] for k in sel], [s["y"][k] for k in sel], color=COLOR[c], ls=ls, lw=0.8, label=lab)
            axes[1].plot(t, [s["x"][k] for k in sel], color=COLOR[c], ls=ls, lw=0.8, label=lab)
            axes[2].plot(t, [s["z"][k] for k in sel], color=COLOR[c], ls=ls, lw=0.8, label=lab)
    axes[0].set_xlabel("X north (m)")
    axes[0].set_ylabel("Y east (m)")
    axes[0].set_aspect("equal", "datalim")
    axes[1].set_xlabel("time in the hold window (s)")
    axes[1].set_ylabel("X (m)")
    axes[2].set_xlabel("time in the hold window (s)")
    axes[2].set_ylabel("Z (m, NED)")
    axes[0].legend(fontsize=7)
    fig.suptitle("S4: position hold in 5 m/s wind with turbulence")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def flight_plot(results, path):
    plt = _mpl()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for src, ls in (("truth", ":"), ("estimator", "-")):
        for c in ("pid", "lqr"):
            r = one(results, scenario="S5", controller=c, source=src, study="")
            if r is None:
                continue
            s = r["series"]
            z0 = s["z"][min(range(len(s["t"])), key=lambda k: abs(s["t"][k]))]
            axes[0].plot(s["t"], [z0 - z for z in s["z"]], color=COLOR[c], ls=ls, lw=1, label=f"{CONTROLLER[c]}, {src}")
            axes[1].plot(s["t"], s["x"], color=COLOR[c], ls=ls, lw=0.8)
    axes[0].set_xlabel("time from the takeoff ACK (s)")
    axes[0].set_ylabel("height above the takeoff point (m)")
    axes[1].set_xlabel("time from the takeoff ACK (s)")
    axes[1].set_ylabel("X (m)")
    axes[0].legend(fontsize=7)
    fig.suptitle("S5: take off to 10 m, hover 30 s, land")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def mission_plot(results, path, scenario="S6"):
    """The square from above (north up, the plan's corners marked) and the height against time
    from the arming, both controllers (colour) and both sources (line style)."""
    plt = _mpl()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.5))
    plan_drawn = False
    for src, ls in (("truth", ":"), ("estimator", "-")):
        for c in ("pid", "lqr"):
            r = one(results, scenario=scenario, controller=c, source=src, study="")
            if r is None:
                continue
            s, m = r["series"], r["mission"]
            lab = f"{CONTROLLER[c]}, {src} (worst leg {m['worst_leg_max_m']:.2f} m)"
            ax.plot(s["y"], s["x"], color=COLOR[c], ls=ls, lw=0.9, label=lab)
            z0 = s["z"][min(range(len(s["t"])), key=lambda k: abs(s["t"][k]))]
            bx.plot(s["t"], [z0 - z for z in s["z"]], color=COLOR[c], ls=ls, lw=0.9, label=lab)
            if not plan_drawn:
                pts = [leg["start"] for leg in m["legs"].values()] + [list(m["legs"].values())[-1]["end"]]
                ax.plot([p[1] for p in pts], [p[0] for p in pts], "o--", color="0.4", ms=5, lw=0.8, label="plan")
                plan_drawn = True
    ax.plot([0], [0], "k^", label="home")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", "datalim")
    ax.set_title("top view (truth)")
    ax.legend(fontsize=7)
    bx.set_xlabel("time from the arming (s)")
    bx.set_ylabel("height above the takeoff point (m)")
    bx.set_title("altitude")
    fig.suptitle(f"{scenario}: a 20 m square mission at 5 m/s, 10 m up")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def mismatch_plot(results, source, path, span=(-2.0, 15.0), scenario="S1"):
    plt = _mpl()
    fig, axes = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
    for r in results:
        if r.get("study") != "S7" or r.get("source") != source or r.get("scenario") != scenario or not r.get("ok"):
            continue
        s = r["series"]
        sel = [k for k, t in enumerate(s["t"]) if span[0] <= t <= span[1]]
        for i, a in enumerate(AXES):
            axes[i % 3][i // 3].plot([s["t"][k] for k in sel], [s[a][k] for k in sel], color=COLOR[r["controller"]],
                                     lw=0.6, alpha=0.6)
    for i, a in enumerate(AXES):
        axes[i % 3][i // 3].set_ylabel(AXIS_LABEL[a])
        axes[i % 3][i // 3].axvline(0, color="orange", ls="--", lw=1)
    axes[0][0].plot([], [], color=COLOR["pid"], label="PID cascade")
    axes[0][0].plot([], [], color=COLOR["lqr"], label="LQ-servo")
    axes[0][0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time from the event (s)")
    fig.suptitle(f"S7: {scenario} at the 8 corners of mass ±20 %, inertia ±20 %, b ±10 %, on "
                 f"{'ground truth' if source == 'truth' else 'the estimator'}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- campaigns ---------------------------------------------------------------------------------

def spread(values):
    """median [p10, p90] (nearest rank) and n."""
    v = sorted(x for x in values if x is not None)
    if not v:
        return "–"
    q = lambda p: v[min(len(v) - 1, max(0, int(round(p * (len(v) - 1)))))]
    med = statistics.median(v)
    f = lambda x: "∞" if math.isinf(x) else f"{x:.2f}"
    return f"{f(med)} [{f(q(0.1))}, {f(q(0.9))}]"


def campaign_table(results):
    """Per scenario, controller and source: median [p10, p90] of each axis's noise-aware
    settling time (or the hold's RMS), stable runs of all."""
    rs = [r for r in results if r.get("study") == "campaign"]
    keys = sorted({(r["scenario"], r["controller"], r["source"]) for r in rs})
    lines = ["| scenario | controller | source | runs ok / stable | " + " | ".join(f"t_s {a}" for a in AXES) + " |",
             "|---|---|---|---|" + "---|" * len(AXES)]
    for sc, c, src in keys:
        group = [r for r in rs if (r["scenario"], r["controller"], r["source"]) == (sc, c, src)]
        ok = [r for r in group if r.get("ok")]
        if ok and "axes" in ok[0]:
            cells = [spread([r["axes"][a]["settling_s"] for r in ok]) for a in AXES]
            n_stable = sum(1 for r in ok if stable(r))
        elif ok and "hold" in ok[0]:
            cells = [f"RMS {spread([r['hold']['horizontal_rms'] for r in ok])} m"] + [""] * (len(AXES) - 1)
            n_stable = sum(1 for r in ok if not r["hold"]["crashed"])
        elif ok and "mission" in ok[0]:
            cells = [f"worst leg max {spread([r['mission']['worst_leg_max_m'] for r in ok])} m"] + [""] * (len(AXES) - 1)
            n_stable = sum(1 for r in ok if r["mission"]["completed"])
        else:
            cells, n_stable = [""] * len(AXES), 0
        lines.append(f"| {sc} | {CONTROLLER[c]} | {src} | {len(ok)}/{len(group)} ok, {n_stable} stable | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
