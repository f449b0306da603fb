"""kestrel-mission (kestrel_tools.mission): the square plan (and each other example plan: lawnmower, DO_JUMP loop, fenced, the square turned 30° off north)
flown end to end on its own SITL at --speed max with a
fixed seed (exit 0, every item reached, each leg within 1.5 m of its line by the plant's truth,
the JSON report and the PNG written); flown twice with the same seed it gives the same truth log
byte for byte, with another seed another; a QGC WPL 110 file read into the same items as the
equivalent .plan; attached to a SITL someone else started (--connect), it flies the square,
measures the legs from the truth that SITL's plant streams (within 1.5 m), says it was attached
(no truth hash) and leaves that SITL running, landed and disarmed. And
the control loop's simulation hold the runner drives (KES_CMD_SIM_HOLD): the clock stands while
held, a command sent while held applies at exactly the held sample, a release runs on, a retry
does not hold again."""

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from kestrel_tools.harness import ACCEPTED, ARMED, CLOCKED, ON_GROUND, Sitl, free_port

from kestrel_tools.mission import attached, planfile

ROOT = Path(__file__).resolve().parents[2]
RUNNER = [sys.executable, "-m", "kestrel_tools.mission"]  # what `kestrel-mission` runs

SQUARE = ROOT / "tools" / "missions" / "square.plan"


def fly_square(tmp_path, seed, name="square", timeout=110, plan=SQUARE, extra=()):
    """kestrel-mission on a plan (the square) at --speed max: (report, output dir)."""
    out = tmp_path / name
    env = dict(os.environ)
    env.setdefault("KESTREL_BIN_DIR", str(ROOT / "target" / "release"))
    # --own-sitl: never attach to a SITL someone else runs on the default ports
    run = subprocess.run([*RUNNER, str(plan), "--own-sitl", "--speed", "max",
                          "--seed", str(seed), "--out", str(out), *extra], capture_output=True, text=True, timeout=timeout,
                         env=env, cwd=tmp_path)
    print(run.stdout[-4000:], run.stderr[-4000:])
    report = json.loads((out / "report.json").read_text()) if (out / "report.json").exists() else {}
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return report, out


@pytest.mark.timeout(120)
def test_the_square_plan_is_flown_and_reported(tmp_path):
    report, out = fly_square(tmp_path, 1)
    assert (out / "report.png").stat().st_size > 10_000
    assert report["result"] == "completed"
    n = len(json.loads(SQUARE.read_text())["mission"]["items"])
    assert sorted({r["seq"] for r in report["reached"]}) == list(range(n)), report["reached"]
    assert report["not_reached"] == []
    assert len(report["legs"]) == 4, report["legs"]  # the four sides (takeoff and landing are vertical)
    for name, leg in report["legs"].items():
        assert leg["max_m"] < 1.5, (name, leg)
    assert report["duration_s"] > 0 and report["energy"]["mAh"] > 0, report


@pytest.mark.timeout(150)
@pytest.mark.parametrize("name", ["lawnmower", "jump", "fenced", "square_30deg"])
def test_every_other_example_plan_is_flown_to_its_end_with_its_report_and_picture(tmp_path, name):
    plan = ROOT / "tools" / "missions" / f"{name}.plan"
    report, out = fly_square(tmp_path, 1, name=name, plan=plan)
    assert report["result"] == "completed", report
    assert (out / "report.png").stat().st_size > 10_000
    assert report["not_reached"] == [], report["not_reached"]
    seqs = [r["seq"] for r in report["reached"]]
    items = json.loads(plan.read_text())["mission"]["items"]
    n = len(items)
    # as PX4 reports them: never a DO_JUMP, nor a RETURN_TO_LAUNCH (it hands over to AUTO.RTL)
    reported = [i for i, item in enumerate(items) if item["command"] not in (177, 20)]
    if name == "jump":
        # the DO_JUMP (item 4) sends the vehicle round items 1-3 again: they are reached 3 times
        assert seqs.count(1) == 3 and seqs.count(3) == 3 and seqs[-1] == n - 1, seqs
    else:
        assert sorted(set(seqs)) == reported, seqs
    if name == "fenced":
        assert report["fence_items"] > 0 and report["rally_points"] > 0, report
    assert report["legs"], report
    for leg, m in report["legs"].items():
        assert m["max_m"] < 1.5, (leg, m)


WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1
1\t0\t3\t22\t0\t0\t0\tnan\t47.397742\t8.545594\t10.0\t1
2\t0\t3\t16\t1.5\t0\t0\tnan\t47.39792186\t8.545594\t10.0\t1
3\t0\t2\t177\t2\t2\t0\t0\t0\t0\t0\t1
4\t0\t3\t21\t0\t0\t0\tnan\t47.397742\t8.545594\t0\t0
"""


def test_a_wpl_file_reads_as_the_equivalent_plan():
    def simple(cmd, frame, params, jump_id, auto=True):
        return {"type": "SimpleItem", "command": cmd, "frame": frame, "params": params, "autoContinue": auto,
                "doJumpId": jump_id}
    plan = {"fileType": "Plan", "geoFence": {"polygons": [], "circles": []}, "rallyPoints": {"points": []},
            "mission": {"plannedHomePosition": [47.397742, 8.545594, 488.0], "items": [
                simple(22, 3, [0, 0, 0, None, 47.397742, 8.545594, 10.0], 1),
                simple(16, 3, [1.5, 0, 0, None, 47.39792186, 8.545594, 10.0], 2),
                # QGC writes a DO_JUMP's target as its doJumpId (2: PX4's item 1)
                simple(177, 2, [2, 2, 0, 0, 0, 0, 0], 3),
                simple(21, 3, [0, 0, 0, None, 47.397742, 8.545594, 0], 4, auto=False)]}}
    a = planfile.parse_wpl(WPL)
    b = planfile.parse_plan_json(plan)
    assert a["home"] == b["home"] == [47.397742, 8.545594, 488.0]
    assert len(a["items"]) == len(b["items"]) == 4

    def key(it):
        nums = it["p"] + [it["lat"], it["lon"], it["z"]]
        return (it["command"], it["frame"], it["autocontinue"], tuple("nan" if math.isnan(v) else round(v, 8) for v in nums))
    assert [key(i) for i in a["items"]] == [key(i) for i in b["items"]]
    assert a["items"][2]["p"][0] == 1.0  # the jump goes to item 1 either way


# The square at seed 1 through both processes, as the code flew it when these were taken
# (issue 19: moving code between files changes no result bit; a change meant to alter the
# flight updates them and says so in its commit).
SQUARE_SEED_1_SHA256 = {
    "pid": "07b04024488a935b5250f78acb339401cd1c9cb8aae3cbf120deefa04bc07ef7",
    "lqr": "6a55abfa87ae3673553fa3114592ffc2ac7de11ff7418e48f78fe801004f3859",
}


@pytest.mark.timeout(300)
def test_the_same_plan_and_seed_give_the_same_truth_log(tmp_path):
    a, _ = fly_square(tmp_path, 1, "a")
    assert a["truth_sha256"] == SQUARE_SEED_1_SHA256["pid"], a
    lqr, _ = fly_square(tmp_path, 1, "lqr", extra=("--controller", "lqr"))
    assert lqr["truth_sha256"] == SQUARE_SEED_1_SHA256["lqr"], lqr
    b, _ = fly_square(tmp_path, 1, "b")
    c, _ = fly_square(tmp_path, 2, "c")
    assert a["truth_sha256"] == b["truth_sha256"], (a, b)
    # the same schedule in simulated time, the same flight
    assert (a["holds_s"], a["reached"], a["legs"]) == (b["holds_s"], b["reached"], b["legs"])
    assert c["truth_sha256"] != a["truth_sha256"]
    # the same MAVLink frames through shared memory instead of loopback UDP: the same flight
    d, _ = fly_square(tmp_path, 1, "d", extra=("--hil-transport", "shm"))
    assert d["truth_sha256"] == a["truth_sha256"], (a, d)


def test_the_runner_picks_its_own_sitl_a_given_address_or_the_api_port_of_the_instance():
    ns = lambda **kw: type("Args", (), dict(dict(instance=None, own_sitl=False, connect=None), **kw))
    assert attached.choose(ns(own_sitl=True)) == ("own", None)
    assert attached.choose(ns()) == ("probe", ("out", "127.0.0.1", 14580))
    assert attached.choose(ns(instance=3)) == ("probe", ("out", "127.0.0.1", 14583))
    assert attached.choose(ns(connect="127.0.0.1:18571")) == ("attach", ("out", "127.0.0.1", 18571))
    assert attached.parse_connect("udpout:10.0.0.2:14580") == ("out", "10.0.0.2", 14580)
    assert attached.parse_connect("udpin:127.0.0.1:14540") == ("in", "127.0.0.1", 14540)
    assert attached.parse_connect(":14580") == ("out", "127.0.0.1", 14580)
    for bad in ("14580", "host:", "udpin:h:0", "h:70000", "h:x"):
        with pytest.raises(ValueError):
            attached.parse_connect(bad)
    assert attached.parse_addr("none") is None and attached.parse_addr("127.0.0.1:19411") == ("127.0.0.1", 19411)


# the user's SITL as fast as it goes: attached, the runner cannot hold it, so its commands land
# where the wall clock puts them (arming 5-60 s in), and its item times must come from the
# streams' arrival times, not from when the runner got round to reading them
SPEED = "max"


@pytest.mark.timeout(90)
def test_attached_to_a_running_sitl_the_runner_flies_measures_from_its_truth_and_leaves_it_running_disarmed(spawn, tmp_path):
    # a user's SITL on free ports (never 14550/14580/19410): its plant streams truth to truth_port,
    # its API link is shared with another client (as MAVSDK holds 14540+i), which the runner leaves alone
    truth_port = free_port()
    sitl = Sitl(spawn, tmp_path, "--", "--truth-addr", f"127.0.0.1:{truth_port}", speed=SPEED, api_client=True)
    sitl.wait_heartbeat()
    sitl.api.wait_heartbeat()
    (api_host, api_port), = sitl.api.m.clients  # the API link's own port, where the runner talks to it
    out = tmp_path / "attached"
    run = subprocess.run([*RUNNER, str(SQUARE),
                          "--connect", f"{api_host}:{api_port}", "--truth-addr", f"127.0.0.1:{truth_port}",
                          "--out", str(out)], capture_output=True, text=True, timeout=70, cwd=tmp_path)
    print(run.stdout[-4000:], run.stderr[-4000:])
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["attached"] is True and report["result"] == "completed", report
    assert "truth_sha256" not in report and "holds_s" not in report  # no determinism claimed
    assert report["track"] == "truth" and report["truth_samples"] > 1000, report
    n = len(json.loads(SQUARE.read_text())["mission"]["items"])
    assert sorted({r["seq"] for r in report["reached"]}) == list(range(n)) and report["not_reached"] == []
    assert len(report["legs"]) == 4, report["legs"]
    # flown on the estimate, measured on truth: the cross-track carries the receiver's error (σ 0.3 m
    # per axis, correlated over 60 s, 0.64-0.96 m in 10 runs), so the bound is the own-SITL runs' 1.5 m;
    # the corners' times come from the truth's nearest approach (a late MISSION_ITEM_REACHED made
    # 1.06-2.05 m legs of the next leg's start)
    assert report["reached_from"].startswith("the truth's nearest approach"), report["reached_from"]
    for name, leg in report["legs"].items():
        assert leg["samples"] > 100 and leg["max_m"] < 1.5, (name, leg)
    assert report["left"] == "landed, disarmed" and (out / "report.png").stat().st_size > 10_000
    # the SITL runs on, landed and disarmed
    assert sitl.proc.proc.poll() is None
    result, hb = sitl.request_message(0, "HEARTBEAT")
    assert hb is not None and not hb.base_mode & ARMED, (result, hb)
    result, ext = sitl.request_message(245, "EXTENDED_SYS_STATE")
    assert ext is not None and ext.landed_state == ON_GROUND, (result, ext)
    t = sitl.sim_ms
    sitl.wait_for(2.0)
    assert sitl.sim_ms >= t + 2000
    log = sitl.proc.stop()
    assert "Mission item 5 reached" in log and "Landed: disarmed" in log, log[-3000:]


KES_CMD_SIM_HOLD = 31010
IN_PROGRESS = 5


@pytest.mark.timeout(120)
def test_a_held_simulation_stands_still_and_commands_sent_while_held_apply_at_the_held_sample(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, "--start-held", speed="max", truth_log=True)
    sitl.wait_heartbeat()
    # --start-held: held at the second sample already
    ack = sitl.command(KES_CMD_SIM_HOLD, 0, full=True)
    assert ack.result == ACCEPTED and 0 < ack.result_param2 < 100, ack
    clock = lambda m: m.get_type() in CLOCKED

    def now_ms():
        result, msg = sitl.request_message(2, "SYSTEM_TIME")  # the autopilot's clock, asked
        assert result == ACCEPTED and msg is not None, result
        return msg.time_boot_ms

    assert now_ms() == ack.result_param2
    # a held clock stands: no telemetry past the held sample in 1.5 s of wall time (the plant
    # resends its sample every 0.5 s, unanswered)
    late = sitl.wait("telemetry past the hold", lambda m: clock(m) and m.time_boot_ms > ack.result_param2,
                     wall_s=1.5, fail=False)
    assert late is None, late
    assert now_ms() == ack.result_param2
    # on to 5 s, by COMMAND_INT: IN_PROGRESS, then ACCEPTED at the first sample at or after it
    answers = []
    sitl.m.mav.command_int_send(sitl.target_system, sitl.target_component, 0, KES_CMD_SIM_HOLD, 0, 0,
                                5.0, 0, 0, 0, 0, 0, 0)
    while not answers or answers[-1].result == IN_PROGRESS:
        answers.append(sitl.wait("KES_CMD_SIM_HOLD's answer",
                                 lambda m: m.get_type() == "COMMAND_ACK" and m.command == KES_CMD_SIM_HOLD, sim_s=10.0))
    assert [a.result for a in answers] == [IN_PROGRESS, ACCEPTED] and answers[-1].result_param2 == 5000, answers
    # while held: arm (the control loop answers from the state at the held sample); released,
    # the vehicle arms at exactly that sample
    assert sitl.command(400, 1) == ACCEPTED, sitl.texts[-3:]
    assert sitl.command(KES_CMD_SIM_HOLD, -1) == ACCEPTED
    sitl.wait_for(1.0)
    # a late retransmission of the 5 s hold (confirmation 1) is answered without holding again
    sitl.m.mav.command_long_send(sitl.target_system, sitl.target_component, KES_CMD_SIM_HOLD, 1, 5.0, 0, 0, 0, 0, 0, 0)
    retry = sitl.wait("the retry's answer", lambda m: m.get_type() == "COMMAND_ACK" and m.command == KES_CMD_SIM_HOLD,
                      sim_s=5.0)
    assert retry.result == ACCEPTED, retry
    t = sitl.sim_ms
    sitl.wait_for(1.0)
    assert sitl.sim_ms >= t + 1000  # not held again
    sitl.command(400, 0, 21196)  # disarm (forced) before the stop
    log = sitl.proc.stop()
    assert "[    5.000 s] Armed" in log, log[-3000:]
    held = re.search(r"simulation holds\s+(\d+) \(resends of a held sample (\d+)", log)
    assert held and int(held.group(1)) == 2 and int(held.group(2)) >= 1, log[-2000:]
    # the plant's truth: the motors still until the held sample, spinning from the next step on
    rows = sitl.truth()
    before = [r for r in rows if r["time_s"] <= 5.0 + 1e-9]
    after = next(r for r in rows if r["time_s"] > 5.0 + 1e-9)
    assert before and all(r["rotor1_radps"] == 0.0 for r in before)
    assert after["rotor1_radps"] > 0.0, after
