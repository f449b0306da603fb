"""tools/run_mission.py: the square plan flown end to end at --speed max with a fixed seed (exit 0,
every item reached, each leg within 1.5 m of its line by the plant's truth, the JSON report and
the PNG written); flown twice with the same seed it gives the same truth log byte for byte, with
another seed another; a QGC WPL 110 file read into the same items as the equivalent .plan. And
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

from sitl import ACCEPTED, CLOCKED, Sitl

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))

import run_mission  # noqa: E402

SQUARE = ROOT / "tools" / "missions" / "square.plan"


def fly_square(tmp_path, seed, name="square", timeout=110):
    """tools/run_mission.py on the square plan at --speed max: (exit status, report, output dir)."""
    out = tmp_path / name
    env = dict(os.environ)
    env.setdefault("KESTREL_BIN_DIR", str(ROOT / "target" / "release"))
    run = subprocess.run([sys.executable, str(ROOT / "tools" / "run_mission.py"), str(SQUARE), "--speed", "max",
                          "--seed", str(seed), "--out", str(out)], capture_output=True, text=True, timeout=timeout,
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
    a = run_mission.parse_wpl(WPL)
    b = run_mission.parse_plan_json(plan)
    assert a["home"] == b["home"] == [47.397742, 8.545594, 488.0]
    assert len(a["items"]) == len(b["items"]) == 4

    def key(it):
        nums = it["p"] + [it["lat"], it["lon"], it["z"]]
        return (it["command"], it["frame"], it["autocontinue"], tuple("nan" if math.isnan(v) else round(v, 8) for v in nums))
    assert [key(i) for i in a["items"]] == [key(i) for i in b["items"]]
    assert a["items"][2]["p"][0] == 1.0  # the jump goes to item 1 either way


@pytest.mark.timeout(300)
def test_the_same_plan_and_seed_give_the_same_truth_log(tmp_path):
    a, _ = fly_square(tmp_path, 1, "a")
    b, _ = fly_square(tmp_path, 1, "b")
    c, _ = fly_square(tmp_path, 2, "c")
    assert a["truth_sha256"] == b["truth_sha256"], (a, b)
    # the same schedule in simulated time, the same flight
    assert (a["holds_s"], a["reached"], a["legs"]) == (b["holds_s"], b["reached"], b["legs"])
    assert c["truth_sha256"] != a["truth_sha256"]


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
