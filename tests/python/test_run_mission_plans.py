"""kestrel-mission (kestrel_tools.mission) refuses a bad plan in one line (issue 18 item 7): a file it cannot decode,
an empty one, one that is no QGC plan, or a plan holding what it cannot send (a NaN latitude, an
altitude that is no number, a command out of MISSION_ITEM_INT's range) ends with exit status 2 and
one line on stderr naming the file and the problem (the item by its index and command), before
any SITL starts; generated bad plans, thousands through the validator and a few through the
command, are each refused that way or accepted as sendable. And each plan file's report goes to
a folder of its own: two plans of the same name never overwrite each other's."""

import copy
import json
import math
import os
import random
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from kestrel_tools.mission import cli, flying, planfile

ROOT = Path(__file__).resolve().parents[2]

RUNNER = [sys.executable, "-m", "kestrel_tools.mission"]  # what `kestrel-mission` runs
PLANS = Path(__file__).resolve().parent / "plans"
MISSIONS = ROOT / "tools" / "missions"
SQUARE = MISSIONS / "square.plan"


@pytest.fixture
def no_sitl(tmp_path):
    """A KESTREL_BIN_DIR whose `kestrel` only leaves a mark: (its folder, the mark's path). A
    refused plan must never start it."""
    bin_dir, mark = tmp_path / "bin", tmp_path / "kestrel-started"
    bin_dir.mkdir()
    fake = bin_dir / "kestrel"
    fake.write_text(f"#!/bin/sh\ntouch '{mark}'\nexit 1\n")
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    return bin_dir, mark


def start(plan, cwd, bin_dir, *extra):
    env = dict(os.environ, KESTREL_BIN_DIR=str(bin_dir))
    return subprocess.Popen([*RUNNER, str(plan), *extra], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def refused(proc, plan, timeout=20):
    """The runner's refusal of `plan`: exit 2, nothing on stdout, one line on stderr naming the
    file, no traceback. Returns that line's problem (after the file's name)."""
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 2, (proc.returncode, out[-2000:], err[-3000:])
    assert "Traceback" not in err and out == "", (out[-2000:], err[-3000:])
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    prefix = f"kestrel-mission: {plan}: "
    assert lines[0].startswith(prefix) and len(lines[0]) > len(prefix), lines[0]
    return lines[0][len(prefix):]


def refuse(plan, cwd, bin_dir, *extra):
    return refused(start(plan, cwd, bin_dir, "--own-sitl", *extra), plan)


# --- one test per finding ---------------------------------------------------------------------

@pytest.mark.parametrize("name, problem", [
    ("junk.plan", "not text: byte 0 (0x89) is not UTF-8"),
    ("not_json.plan", "not JSON (line 1, column 1"),
    ("truncated.plan", "not JSON (line 28, column 20"),
    ("empty.plan", "empty file"),
])
def test_an_undecodable_plan_is_refused_in_one_line_without_a_traceback(tmp_path, no_sitl, name, problem):
    problem_seen = refuse(PLANS / name, tmp_path, no_sitl[0])
    assert problem_seen.startswith(problem), problem_seen
    assert not no_sitl[1].exists() and not (tmp_path / "runs").exists()


def test_an_empty_object_is_refused_naming_the_problem(tmp_path, no_sitl):
    # it was uploaded as an empty mission, and the arming refused: "Mission denied: no mission"
    problem = refuse(PLANS / "empty_object.plan", tmp_path, no_sitl[0])
    assert problem == "not a QGC plan: an empty object (no fileType, no mission)", problem
    assert not no_sitl[1].exists() and not (tmp_path / "runs").exists()


@pytest.mark.timeout(30)
def test_a_nan_latitude_is_refused_before_any_upload_naming_the_item(tmp_path, no_sitl):
    # it was uploaded as (0, 0) and waited for until the plan's time budget ran out; refused, it
    # needs no SITL (the fake kestrel would leave its mark) and returns at once, attached or not
    for extra in ((), ("--connect", "127.0.0.1:9")):
        proc = start(PLANS / "nan_latitude.plan", tmp_path, no_sitl[0], *extra)
        problem = refused(proc, PLANS / "nan_latitude.plan", timeout=10)
        assert problem == "item 1 (command 16 NAV_WAYPOINT): latitude (param 5) is NaN, not a finite number", problem
    assert not no_sitl[1].exists() and not (tmp_path / "runs").exists()


@pytest.mark.timeout(120)
def test_two_plans_with_the_same_name_get_two_reports(tmp_path):
    # runs/<stem>/ was the report's folder: b/square.plan overwrote a/square.plan's report
    plans = []
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        plans.append(tmp_path / d / "square.plan")
        plans[-1].write_bytes(SQUARE.read_bytes())
    env = dict(os.environ)
    env.setdefault("KESTREL_BIN_DIR", str(ROOT / "target" / "release"))
    for plan in plans:
        run = subprocess.run([*RUNNER, str(plan.relative_to(tmp_path)), "--own-sitl", "--speed", "max"],
                             capture_output=True, text=True, timeout=55, env=env, cwd=tmp_path)
        assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    reports = sorted((tmp_path / "runs").glob("*/report.json"))
    assert len(reports) == 2, reports
    assert {json.loads(r.read_text())["plan"] for r in reports} == {"a/square.plan", "b/square.plan"}
    for r in reports:
        assert r.parent.name.startswith("square-") and (r.parent / "report.png").stat().st_size > 10_000
    assert {r.parent.name for r in reports} == {cli.default_out(p).name for p in plans}


def test_the_report_folder_is_one_per_plan_file():
    a, b = Path("/x/a/square.plan"), Path("/x/b/square.plan")
    assert cli.default_out(a) == cli.default_out(Path("/x/a/../a/square.plan"))
    assert cli.default_out(a) != cli.default_out(b)
    assert cli.default_out(a).parent == Path("runs") and cli.default_out(a).name.startswith("square-")


def test_the_runner_help_says_where_the_report_goes():
    run = subprocess.run([*RUNNER, "--help"], capture_output=True, text=True, timeout=20)
    assert run.returncode == 0, run.stderr
    assert "runs/STEM-HASH/" in run.stdout and "full path" in run.stdout, run.stdout


# --- every bad-plan fixture, and the good plans ---------------------------------------------------

FIXTURES = {
    "junk.plan": "not text: byte 0 (0x89) is not UTF-8",
    "not_json.plan": "not JSON (line 1, column 1: Expecting value)",
    "truncated.plan": "not JSON (line 28, column 20: Expecting value)",
    "empty.plan": "empty file",
    "empty_object.plan": "not a QGC plan: an empty object (no fileType, no mission)",
    "top_level_list.plan": "not a QGC plan: the top level is a list, not an object",
    "wrong_file_type.plan": 'not a QGC plan: fileType "GeoFence", not "Plan"',
    "no_items.plan": "not a QGC plan: no mission.items",
    "items_not_a_list.plan": "not a QGC plan: mission.items is an object, not a list",
    "no_mission_items.plan": "no mission items",
    "complex_item.plan": 'item 1: type "ComplexItem" (the runner flies only SimpleItem)',
    "nan_latitude.plan": "item 1 (command 16 NAV_WAYPOINT): latitude (param 5) is NaN, not a finite number",
    "infinite_longitude.plan": "item 2 (command 16 NAV_WAYPOINT): longitude (param 6) is Infinity, not a finite number",
    "latitude_out_of_range.plan": "item 3 (command 16 NAV_WAYPOINT): latitude (param 5) 91.5 out of range (-90 to 90)",
    "string_altitude.plan": 'item 1 (command 16 NAV_WAYPOINT): altitude (param 7) is a string ("10 m"), not a number',
    "missing_altitude.plan": "item 2 (command 16 NAV_WAYPOINT): no altitude (param 7)",
    "command_out_of_range.plan": "item 4: command 70000 cannot be sent (a whole number 0-65535)",
    "fence_vertex_nan.plan": "geoFence polygon 0 vertex 2: latitude is NaN, not a finite number",
    "nan_latitude.waypoints": "item 1 (command 16 NAV_WAYPOINT): no latitude (param 5)",
    "bad_line.waypoints": 'line 3: field 11 "ten" is not a number',
}


def test_every_bad_plan_fixture_is_refused_in_one_line_by_the_validator_and_by_main(tmp_path, monkeypatch, capsys):
    assert sorted(p.name for p in PLANS.iterdir()) == sorted(FIXTURES)
    for name, problem in FIXTURES.items():
        with pytest.raises(planfile.PlanError) as e:
            planfile.load(PLANS / name)
        assert str(e.value) == problem, name

    def no(*args, **kw):
        raise AssertionError("a refused plan reached the flight")

    # main() in this process (the subprocess tests above and below run the command itself)
    monkeypatch.setattr(cli, "fly", no)
    monkeypatch.setattr(cli, "attached_client", no)
    monkeypatch.chdir(tmp_path)
    for name, problem in FIXTURES.items():
        for extra in (["--own-sitl"], []):
            assert cli.main([str(PLANS / name), *extra]) == 2, name
            out, err = capsys.readouterr()
            assert out == "" and err == f"kestrel-mission: {PLANS / name}: {problem}\n", (name, out, err)
    assert not (tmp_path / "runs").exists()


def test_a_missing_file_a_folder_and_a_bad_address_are_refused_in_one_line(tmp_path, no_sitl):
    assert refuse(tmp_path / "nowhere.plan", tmp_path, no_sitl[0]) == "cannot read it: No such file or directory"
    assert refuse(tmp_path, tmp_path, no_sitl[0]).startswith("cannot read it: ")
    run = subprocess.run([*RUNNER, str(SQUARE), "--connect", "nowhere"], capture_output=True,
                         text=True, timeout=20)
    assert run.returncode == 2 and "Traceback" not in run.stderr and "--connect 'nowhere'" in run.stderr, run.stderr


def test_the_example_plans_and_what_qgc_leaves_unset_are_accepted():
    for plan in sorted(MISSIONS.glob("*.plan")):
        assert_sendable(planfile.load(plan))
    doc = json.loads(SQUARE.read_text())
    items = doc["mission"]["items"]
    # a TAKEOFF and a LAND with no position (null, as QGC writes "not set"): where the vehicle is
    for k in (0, len(items) - 1):
        items[k]["params"][4:6] = [None, None]
    items[1]["params"][3] = None  # a yaw left to the vehicle
    plan = planfile.read_plan(json.dumps(doc).encode())
    assert math.isnan(plan["items"][0]["lat"]) and math.isnan(plan["items"][1]["p"][3])
    assert_sendable(plan)
    # NaN in params 1-4 (as Python's json writes a float("nan")) is MAVLink's "not set" too
    items[2]["params"][3] = math.nan
    assert math.isnan(planfile.read_plan(json.dumps(doc).encode())["items"][2]["p"][3])
    # ... but a waypoint needs a position, and no parameter is infinite
    for k, v, problem in ((4, None, "no latitude (param 5)"), (0, math.inf, "param 1 is Infinity, not a finite number")):
        bad = copy.deepcopy(doc)
        bad["mission"]["items"][1]["params"][k] = v
        with pytest.raises(planfile.PlanError) as e:
            planfile.read_plan(json.dumps(bad).encode())
        assert str(e.value) == f"item 1 (command 16 NAV_WAYPOINT): {problem}"


def test_a_plan_far_from_its_home_that_cannot_be_shifted_to_the_plants_is_refused(tmp_path, no_sitl):
    # the square at 80° north, its home at 80° south: 160° north of the plant's home is past the pole
    doc = json.loads(SQUARE.read_text())
    doc["mission"]["plannedHomePosition"] = [-80.0, 8.545594, 488.0]
    for it in doc["mission"]["items"]:
        it["params"][4] += 80.0 - 47.397742
    path = tmp_path / "far.plan"
    path.write_text(json.dumps(doc))
    planfile.load(path)  # as written it is in range
    problem = refuse(path, tmp_path, no_sitl[0])
    assert problem.startswith("shifted to the plant's home: item 0 (command 22 NAV_TAKEOFF): latitude (param 5) "), problem
    assert problem.endswith("out of range (-90 to 90)") and not no_sitl[1].exists()


# --- generated bad plans --------------------------------------------------------------------------

MAV = mavutil.mavlink.MAVLink(None, 255, 190)


def assert_sendable(plan):
    """What the runner accepted it can send: each item packs into MISSION_ITEM_INT as upload()
    sends it, the plan shifted to the plant's home still does (or is refused in one line), and
    its time budget is a number."""
    def pack(p):
        for kind, name in ((0, "items"), (1, "fence"), (2, "rally")):
            for seq, i in enumerate(p[name]):
                mavutil.mavlink.MAVLink_mission_item_int_message(
                    1, 1, seq, i["frame"], i["command"], 0, int(i["autocontinue"]), *i["p"],
                    *flying.item_xyz(i), kind).pack(MAV)
    pack(plan)
    shifted, _ = planfile.shifted(plan, planfile.PLANT_HOME)
    try:
        planfile.check_plan(shifted, "shifted")
    except planfile.PlanError as e:
        assert_one_line(e)
    else:
        pack(shifted)
        assert not math.isnan(flying.sim_budget(shifted, planfile.legs_ne(shifted, planfile.PLANT_HOME)))


def assert_one_line(e):
    msg = str(e)
    assert msg and "\n" not in msg and "\r" not in msg and len(msg) < 300, msg


def verdict(data):
    """read_plan on `data` (bytes): "refused" (a PlanError of one line) or "accepted" (sendable);
    anything else raised fails the test."""
    try:
        plan = planfile.read_plan(data)
    except planfile.PlanError as e:
        assert_one_line(e)
        return "refused"
    assert_sendable(plan)
    return "accepted"


BAD_NUMBERS = [math.nan, math.inf, -math.inf, 1e300, -1e300, 3.5e38, -1e39, 2 ** 64, -2 ** 63, 1e10, 91.0, -181.0,
               -1000.0, 1e-320, 0, -1, 65536, 1.5]
WORDS = ["Plan", "SimpleItem", "ComplexItem", "", "16", "\n", "NaN", "fileType", "mission", "items"]
KEYS = ["fileType", "mission", "items", "type", "command", "frame", "params", "autoContinue", "doJumpId",
        "plannedHomePosition", "geoFence", "polygons", "polygon", "circles", "circle", "center", "radius",
        "inclusion", "rallyPoints", "points", "version", "x"]


def random_json(rng, depth=0):
    r = rng.random()
    if depth > 3 or r < 0.3:
        return rng.choice([None, True, False, rng.choice(BAD_NUMBERS), rng.uniform(-200, 200),
                           rng.randrange(-5, 70000), rng.choice(WORDS)])
    if r < 0.6:
        return [random_json(rng, depth + 1) for _ in range(rng.randrange(0, 8))]
    return {rng.choice(KEYS): random_json(rng, depth + 1) for _ in range(rng.randrange(0, 6))}


def random_plan_shaped(rng):
    """A plan's outline with random insides: the checks past the top level get exercised."""
    def item():
        it = {"type": rng.choice(["SimpleItem"] * 4 + [random_json(rng, 3)]),
              "command": rng.choice([16, 22, 21, 20, 177, 17, 19, 5001, 31010, random_json(rng, 3)]),
              "frame": rng.choice([3, 2, 0, 6, 1, random_json(rng, 3)]),
              "params": [rng.choice([0, None, 47.3978, 8.5456, 10.0, random_json(rng, 3)]) for _ in range(rng.choice([7, 7, 7, 6, 8, 0]))]}
        for k in list(it):
            if rng.random() < 0.1:
                del it[k]
        return it
    return {"fileType": rng.choice(["Plan"] * 5 + [random_json(rng, 3)]),
            "mission": {"items": [item() for _ in range(rng.randrange(0, 6))],
                        "plannedHomePosition": rng.choice([[47.397742, 8.545594, 488.0], None, random_json(rng, 2)])},
            "geoFence": rng.choice([{"polygons": [], "circles": []}, random_json(rng, 1)]),
            "rallyPoints": rng.choice([{"points": [[47.3978, 8.5457, 15.0]]}, random_json(rng, 1)])}


def paths(obj, here=()):
    """Every place in a JSON tree, as a tuple of keys and indices."""
    yield here
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from paths(v, here + (k,))
    elif isinstance(obj, list):
        for k, v in enumerate(obj):
            yield from paths(v, here + (k,))


def mutated(rng, doc):
    """A valid plan with one to three places changed: a bad number (NaN, ±inf, huge, out of
    range), a random JSON value, or the place removed."""
    doc = copy.deepcopy(doc)
    for _ in range(rng.randrange(1, 4)):
        where = rng.choice([p for p in paths(doc) if p])
        parent = doc
        for k in where[:-1]:
            parent = parent[k]
        r = rng.random()
        if r < 0.6:
            parent[where[-1]] = rng.choice(BAD_NUMBERS)
        elif r < 0.9:
            parent[where[-1]] = random_json(rng, 2)
        else:
            del parent[where[-1]]
    return doc


WPL_LINES = [
    "QGC WPL 110",
    "0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1",
    "1\t0\t3\t22\t0\t0\t0\tnan\t47.397742\t8.545594\t10.0\t1",
    "2\t0\t3\t16\t1.5\t0\t0\tnan\t47.39792186\t8.545594\t10.0\t1",
    "3\t0\t2\t177\t2\t2\t0\t0\t0\t0\t0\t1",
    "4\t0\t3\t21\t0\t0\t0\tnan\t47.397742\t8.545594\t0\t0",
]


def mutated_wpl(rng):
    lines = [ln.split("\t") for ln in WPL_LINES[1:]]
    for _ in range(rng.randrange(1, 3)):
        ln = rng.choice(lines)
        k = rng.randrange(len(ln))
        ln[k] = rng.choice(["nan", "inf", "-inf", "1e300", "1e39", "91", "-181", "70000", "-1", "x", "", "1.5", "0"])
        if rng.random() < 0.1 and len(ln) > 1:
            del ln[rng.randrange(1, len(ln)):]  # a short line
    return ("\n".join([WPL_LINES[0]] + ["\t".join(ln) for ln in lines]) + "\n").encode()


def cases(rng):
    """(label, bytes) of generated plans: random JSON, plan-shaped random JSON, mutations of the
    example plans, WPL mutations, and random or cut bytes."""
    examples = [json.loads(p.read_text()) for p in sorted(MISSIONS.glob("*.plan"))]
    for n in range(400):
        yield f"random JSON {n}", json.dumps(random_json(rng)).encode()
    for n in range(400):
        yield f"plan-shaped {n}", json.dumps(random_plan_shaped(rng)).encode()
    for n in range(1500):
        yield f"mutated example {n}", json.dumps(mutated(rng, rng.choice(examples))).encode()
    for n in range(300):
        yield f"mutated WPL {n}", mutated_wpl(rng)
    square = SQUARE.read_bytes()
    for n in range(150):
        yield f"random bytes {n}", bytes(rng.randrange(256) for _ in range(rng.randrange(0, 64)))
        cut = bytearray(square[:rng.randrange(len(square))])
        if cut and rng.random() < 0.5:
            cut[rng.randrange(len(cut))] = rng.randrange(256)
        yield f"cut square {n}", bytes(cut)


@pytest.mark.timeout(60)
def test_generated_bad_plans_are_refused_in_one_line_or_accepted_as_sendable(tmp_path, no_sitl):
    rng = random.Random(18_7)
    seen = {"refused": [], "accepted": []}
    for label, data in cases(rng):
        try:
            seen[verdict(data)].append((label, data))
        except Exception as e:  # noqa: BLE001  (any other end is the finding: say which case)
            raise AssertionError(f"{label}: {type(e).__name__}: {e}\n{data[:600]!r}") from e
    # both ends are reached, by many cases (a generator that only made junk would prove nothing)
    assert len(seen["refused"]) > 1500 and len(seen["accepted"]) > 300, {k: len(v) for k, v in seen.items()}
    accepted_mutations = [lbl for lbl, _ in seen["accepted"] if lbl.startswith("mutated example")]
    assert len(accepted_mutations) > 100, len(accepted_mutations)
    # a few through the command: the same one line, exit 2, no SITL
    picks = [next(c for c in seen["refused"] if c[0].startswith(kind))
             for kind in ("random JSON", "plan-shaped", "mutated example", "mutated WPL", "random bytes")]
    procs = []
    for k, (label, data) in enumerate(picks):
        path = tmp_path / f"generated{k}.plan"
        path.write_bytes(data)
        procs.append((label, path, data, start(path, tmp_path, no_sitl[0], "--own-sitl")))
    for label, path, data, proc in procs:
        with pytest.raises(planfile.PlanError) as e:
            planfile.read_plan(data)
        assert refused(proc, path) == str(e.value), label
    assert not no_sitl[1].exists() and not (tmp_path / "runs").exists()
