//! A plant killed with SIGKILL and started again is a new simulation for the autopilot, which
//! flies it again without a restart of its own: while disarmed it resets and becomes ready
//! again; in flight it takes the restart as a sensor failure (failsafe: motors stopped,
//! disarmed) and then recovers the same way.

mod common;

use std::process::Command;

use common::{autopilot_command, bin, free_port, Gcs, Proc, TempDir};
use mavlink::dialects::common::*;

fn start_plant(hil: u16, dir: &TempDir, n: u32) -> Proc {
    Proc::start(
        Command::new(bin("firmware-sim")).args([
            "--bind",
            &format!("127.0.0.1:{hil}"),
            "--speed",
            "max",
            "--truth-addr",
            "none",
        ]),
        dir.join(&format!("plant{n}.log")),
    )
}

const NAN: f32 = f32::NAN;

#[test]
fn a_restarted_plant_is_flown_again_without_restarting_the_autopilot() {
    let dir = TempDir::new("restart");
    let (hil, gcs_port) = (free_port(), free_port());
    let mut gcs = Gcs::new(gcs_port);
    let autopilot = Proc::start(
        &mut autopilot_command(hil, gcs_port),
        dir.join("kestrel.log"),
    );
    let mut plant = start_plant(hil, &dir, 1);
    gcs.wait_text("Ready to arm", 0, &[&autopilot, &plant]);

    // killed while disarmed: a new simulation, ready again
    let _ = plant.child.kill();
    let _ = plant.child.wait();
    let mark = gcs.texts.len();
    gcs.wait_text("Sensor timeout", mark, &[&autopilot]);
    plant = start_plant(hil, &dir, 2);
    gcs.wait_text("Simulator restarted", mark, &[&autopilot, &plant]);
    gcs.wait_text("Ready to arm", mark, &[&autopilot, &plant]);

    // and it flies: arm, take off, climb
    let logs = [&autopilot, &plant];
    gcs.arm(&logs);
    assert_eq!(
        gcs.command(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, NAN, NAN, NAN, NAN],
            &logs
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    // MIS_TAKEOFF_ALT's default, 2.5 m
    gcs.wait("a climb to 2 m", 120, &logs, |g| g.relative_alt_mm > 2000);

    // killed in flight: a failsafe, disarmed, then a new simulation ready to fly again
    let _ = plant.child.kill();
    let _ = plant.child.wait();
    let mark = gcs.texts.len();
    plant = start_plant(hil, &dir, 3);
    let logs = [&autopilot, &plant];
    gcs.wait_text("Failsafe: simulator restarted in flight", mark, &logs);
    gcs.wait("disarmed after the failsafe", 30, &logs, |g| !g.armed);
    gcs.wait_text("Ready to arm", mark, &logs);
    gcs.arm(&logs);
    drop(plant);
    drop(autopilot);
}
