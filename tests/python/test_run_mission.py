"""tools/run_mission.py: the square plan flown end to end at --speed max with a fixed seed (exit 0,
every item reached, each leg within 1.5 m of its line by the plant's truth, the JSON report and
the PNG written), and a QGC WPL 110 file read into the same items as the equivalent .plan."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))

import run_mission  # noqa: E402

SQUARE = ROOT / "tools" / "missions" / "square.plan"


@pytest.mark.timeout(120)
def test_the_square_plan_is_flown_and_reported(tmp_path):
    out = tmp_path / "square"
    env = dict(os.environ)
    env.setdefault("KESTREL_BIN_DIR", str(ROOT / "target" / "release"))
    run = subprocess.run([sys.executable, str(ROOT / "tools" / "run_mission.py"), str(SQUARE), "--speed", "max",
                          "--seed", "1", "--out", str(out)], capture_output=True, text=True, timeout=110, env=env,
                         cwd=tmp_path)
    print(run.stdout[-4000:], run.stderr[-4000:])
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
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
