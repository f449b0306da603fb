"""The scenarios S1-S7 and the plant vehicles of the model-mismatch study: pure data and text.

Every scenario is flown the same way on the two-process SITL (`kestrel sitl --speed max`): the
vehicle starts on the ground, a ground station arms it and takes off to the hover height
(MAVLink, as kestrel_tools.harness does), and the scenario's event comes at a fixed simulated time
(EVENT_TIME), well after the takeoff has settled. The thesis's studies start in the air; S1 poses
its initial state to the hovering autopilot with the plant's `set_state` event, so the response
is the thesis's initial-condition response about the hover point the autopilot holds.
"""

from dataclasses import dataclass, field
from importlib import resources
import itertools
import random
from pathlib import PurePosixPath

# When the studied event happens, simulated s: ready to arm takes about 17 s (the estimator
# converging on the ground), the takeoff to 8 m about 4 s, then 20 s of hover settle it.
EVENT_TIME = 45.0
# How long after the event the response is recorded, s: over twice the longest thesis time.
RESPONSE_S = 30.0
HOVER_Z = -8.0  # the thesis's equilibrium: 8 m up (NED)

AXES = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class Marker:
    """A disturbance drawn on the plots: from `time` for `duration` s (0: an instant)."""
    time: float
    label: str
    duration: float = 0.0


@dataclass(frozen=True)
class Scenario:
    key: str
    title: str
    # "step": the response to an initial error (S1); "disturbance": the return after a push
    # (S2, S3); "hold": position hold in wind (S4); "flight": takeoff, hover, land (S5);
    # "mission": a plan flown in AUTO.MISSION from the ground (S6)
    kind: str
    toml: str
    takeoff_alt: float = -HOVER_Z
    event_time: float = EVENT_TIME
    duration: float = EVENT_TIME + RESPONSE_S
    markers: tuple = ()
    plant_args: tuple = ()
    note: str = ""
    plan: str = ""  # S6: the QGroundControl .plan flown, relative to the repository


def _event(kind, time=EVENT_TIME, **fields):
    lines = ["[[event]]", f"time = {time}", f'kind = "{kind}"']
    for k, v in fields.items():
        lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def _toml_value(v):
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v))


def s1_initial_condition(position=(2.0, 3.0, -10.0), attitude=(0.2, 0.4, 0.8)):
    """The thesis's x0 (X 2, Y 3, 10 m up, φ 0.2, θ 0.4, ψ 0.8) posed to the autopilot hovering at
    (0, 0, 8 m up), ψ 0."""
    toml = (f'name = "S1 initial condition"\n\n'
            + _event("set_state", position=list(position), attitude=list(attitude)))
    return Scenario("S1", "initial condition X 2, Y 3, 10 m up, φ 0.2, θ 0.4, ψ 0.8 rad → hover at 8 m",
                    "step", toml, markers=(Marker(EVENT_TIME, "x0 posed"),))


def s2_wind_disturbance(velocity=(2.0, 3.0, 2.0), body_rates=(0.4, 0.6, 0.8)):
    """The thesis's disturbance I: steps added to the velocity states while hovering."""
    toml = ('name = "S2 velocity and rate steps"\n\n'
            + _event("velocity_kick", velocity=list(velocity))
            + "\n" + _event("rate_kick", body_rates=list(body_rates)))
    return Scenario("S2", "velocity steps Ẋ +2, Ẏ +3, Ż +2 m/s and rate steps +0.4, +0.6, +0.8 rad/s",
                    "disturbance", toml, markers=(Marker(EVENT_TIME, "kicks"),))


SIDE_JERK_N = 5.0  # about 1 g on the 0.5 kg DraganFlyer
SIDE_JERK_S = 0.2  # so 1 N·s: 2 m/s of velocity change


def s3_side_jerk(axis):
    """The thesis's disturbance II, a push on the acceleration: along −X, or down (+Z, NED)."""
    force = {"x": [-SIDE_JERK_N, 0.0, 0.0], "z": [0.0, 0.0, SIDE_JERK_N]}[axis]
    toml = (f'name = "S3 side jerk along {"−X" if axis == "x" else "+Z (down)"}"\n\n'
            + _event("force_impulse", force=force, duration=SIDE_JERK_S))
    what = "−X" if axis == "x" else "the vertical (down)"
    return Scenario(f"S3{axis}", f"side jerk: {SIDE_JERK_N:g} N for {SIDE_JERK_S:g} s along {what}",
                    "disturbance", toml, markers=(Marker(EVENT_TIME, "impulse", SIDE_JERK_S),))


WIND = (5.0, 0.0, 0.0)
# Dryden (MIL-F-8785C, low altitude) with the wind at 20 ft of 5 m/s: σ_w = 0.1 W20 = 0.5 m/s; at
# the hover height of 8 m σ_u = σ_v = 1.91 σ_w = 0.95 m/s, L_u = L_v = 56 m, L_w = 8 m
DRYDEN_SIGMA_W = 0.1 * WIND[0]
HOLD_S = 60.0


def s4_wind():
    """Steady 5 m/s wind from the start (the vehicle takes off into it) with Dryden turbulence
    carried by it: position hold judged over HOLD_S from EVENT_TIME."""
    toml = (f'name = "S4 5 m/s wind with Dryden turbulence"\nwind = {_toml_value(WIND)}\n'
            f'turbulence_model = "dryden"\nturbulence = {DRYDEN_SIGMA_W!r}\nturbulence_altitude = {-HOVER_Z!r}\n')
    return Scenario("S4", f"steady {WIND[0]:g} m/s wind (north) with Dryden turbulence (σ_w {DRYDEN_SIGMA_W:g} m/s, "
                    f"σ_u = σ_v 0.95 m/s at 8 m): position hold", "hold", toml,
                    duration=EVENT_TIME + HOLD_S, markers=(Marker(EVENT_TIME, "hold window", HOLD_S),))


def s5_flight():
    """Take off to 10 m, hover 30 s, land (the flight compared with PX4)."""
    return Scenario("S5", "take off to 10 m, hover 30 s, land", "flight", 'name = "S5 takeoff, hover, land"\n',
                    takeoff_alt=10.0, duration=150.0)


SQUARE_PLAN = "tools/missions/square.plan"
# the square's 20 m sides, its 10 m altitude and its 5 m/s (MPC_XY_CRUISE) legs
SQUARE_SIDE_M = 20.0
SQUARE_ALT_M = 10.0


def plan_path(scenario):
    """The plan file a mission scenario flies, as this package holds it (its missions/ folder: a
    link to the repository's tools/missions, so an installed package has it too)."""
    return resources.files(__package__) / "missions" / PurePosixPath(scenario.plan).name


def s6_square():
    """A 20 m square at 5 m/s and 10 m up (tools/missions/square.plan: takeoff, four corners,
    land), flown in AUTO.MISSION from the ground to the disarm; no plant event."""
    return Scenario("S6", f"a {SQUARE_SIDE_M:g} m square mission at 5 m/s, {SQUARE_ALT_M:g} m up", "mission",
                    'name = "S6 20 m square mission at 5 m/s"\n', takeoff_alt=SQUARE_ALT_M, duration=200.0,
                    plan=SQUARE_PLAN)


def all_scenarios():
    """S1-S6 in order (S7 is S1 and S2 on mismatched plants)."""
    return [s1_initial_condition(), s2_wind_disturbance(), s3_side_jerk("x"), s3_side_jerk("z"), s4_wind(),
            s5_flight(), s6_square()]


def by_key(key):
    for s in all_scenarios():
        if s.key == key:
            return s
    raise KeyError(key)


# --- S7: model mismatch ------------------------------------------------------------------------

# The DraganFlyer IV (Vehicle::draganflyer, the autopilot's model).
NOMINAL = {"mass": 0.5, "inertia": (0.0086, 0.0086, 0.0172), "thrust_coefficient": 3.13e-5}
CORNER_SPREAD = {"mass": 0.20, "inertia": 0.20, "thrust_coefficient": 0.10}


@dataclass(frozen=True)
class Mismatch:
    """Factors of the plant's mass, inertia and thrust coefficient over the autopilot's model."""
    mass: float = 1.0
    inertia: float = 1.0
    thrust_coefficient: float = 1.0

    @property
    def label(self):
        pct = lambda f: f"{(f - 1) * 100:+.0f}%"
        return f"m {pct(self.mass)}, J {pct(self.inertia)}, b {pct(self.thrust_coefficient)}"

    def is_nominal(self):
        return self.mass == self.inertia == self.thrust_coefficient == 1.0


def corners(spread=CORNER_SPREAD):
    """The 8 corners of the mismatch box: mass ±20 %, inertia ±20 %, thrust coefficient ±10 %."""
    return [Mismatch(1 + sm * spread["mass"], 1 + si * spread["inertia"], 1 + sb * spread["thrust_coefficient"])
            for sm, si, sb in itertools.product((-1, 1), repeat=3)]


def random_mismatch(rng: random.Random, spread=CORNER_SPREAD):
    """A mismatch drawn uniformly inside the box (Monte-Carlo campaigns)."""
    return Mismatch(*(1 + rng.uniform(-spread[k], spread[k]) for k in ("mass", "inertia", "thrust_coefficient")))


def vehicle_toml(m: Mismatch):
    """The plant's vehicle file for a mismatch: the DraganFlyer with scaled mass, inertia and b
    (every other field keeps Vehicle::draganflyer's value)."""
    j = [NOMINAL["inertia"][i] * m.inertia for i in range(3)]
    return (f'name = "DraganFlyer IV, {m.label}"\n'
            f"mass = {NOMINAL['mass'] * m.mass!r}\n"
            f"inertia = [{j[0]!r}, {j[1]!r}, {j[2]!r}]\n"
            f"thrust_coefficient = {NOMINAL['thrust_coefficient'] * m.thrust_coefficient!r}\n")


@dataclass
class Job:
    """One flight: a scenario, a controller, a feedback source, a seed, a plant mismatch."""
    scenario: Scenario
    controller: str  # pid | lqr
    source: str  # truth | estimator
    seed: int = 1
    mismatch: Mismatch = field(default_factory=Mismatch)
    study: str = ""  # S7 for the mismatch corners, "campaign" for Monte-Carlo runs
    # the plant's GPS error: "receiver" (its default, a wandering bias) or "white"
    gps: str = "receiver"
    # parameters set (PARAM_SET) before arming, e.g. {"FD_FAIL_R": 0} for a diagnostic flight
    params: tuple = ()

    @property
    def plant_args(self):
        return ("--gps-error", "white") if self.gps == "white" else ()

    @property
    def name(self):
        s = f"{self.scenario.key}_{self.controller}_{self.source}_seed{self.seed}"
        if self.gps != "receiver":
            s += f"_{self.gps}gps"
        for k, v in self.params:
            s += f"_{k}{v:g}"
        if not self.mismatch.is_nominal():
            m = self.mismatch
            s += f"_m{m.mass:.3f}_J{m.inertia:.3f}_b{m.thrust_coefficient:.3f}"
        return (self.study + "_" if self.study else "") + s


def gps_for(scenario, source):
    """The responses (S1-S3) with the estimator fly with white GPS noise: the receiver's
    wandering bias would move the hover point in truth by more than the 2 % bands over the
    response (the README's hover figures say so); S4 and S5 keep the receiver's error."""
    return "white" if source == "estimator" and scenario.kind in ("step", "disturbance") else "receiver"


def s7_jobs(controllers=("pid", "lqr"), sources=("truth", "estimator"), seed=1):
    """S7: at each of the 8 corners, S1 on ground truth (a posed state no estimator can follow:
    see S1) and S2 on each source."""
    jobs = []
    for m in corners():
        for c in controllers:
            if "truth" in sources:
                jobs.append(Job(s1_initial_condition(), c, "truth", seed, m, "S7"))
            for src in sources:
                sc = s2_wind_disturbance()
                jobs.append(Job(sc, c, src, seed, m, "S7", gps_for(sc, src)))
    return jobs


def evaluation_jobs(keys, controllers=("pid", "lqr"), sources=("truth", "estimator"), seed=1, s7=True):
    """The flights of one evaluation: each scenario for each controller and source, and S7
    when asked."""
    jobs = [Job(by_key(k), c, src, seed, gps=gps_for(by_key(k), src)) for k in keys for c in controllers
            for src in sources]
    if s7:
        jobs += s7_jobs(controllers, sources, seed)
    return jobs


def campaign_jobs(keys, n, controllers=("pid", "lqr"), sources=("truth", "estimator"), seed=1):
    """N seeds × random mismatch per scenario, controller and source; the same N draws for each
    controller and source (paired comparisons)."""
    rng = random.Random(seed)
    draws = [(rng.randrange(1, 2**31), random_mismatch(rng)) for _ in range(n)]
    return [Job(by_key(k), c, src, s, m, "campaign", gps_for(by_key(k), src)) for k in keys for (s, m) in draws
            for c in controllers for src in sources]
