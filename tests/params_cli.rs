//! Command-line overrides apply to the run and are not written into the parameter file; the
//! changes a ground station makes are.

mod common;

use common::{autopilot_command, free_port, Gcs, Proc, TempDir};

#[test]
fn the_parameter_file_gets_accepted_changes_but_not_command_line_overrides() {
    let dir = TempDir::new("params-cli");
    let file = dir.join("params.toml");
    std::fs::write(&file, "MPC_Z_P = 2.0\n").unwrap();
    let gcs_port = free_port();
    let mut gcs = Gcs::new(gcs_port);
    let autopilot = Proc::start(
        autopilot_command(free_port(), gcs_port)
            .args(["--controller", "lqr", "--params"])
            .arg(&file),
        dir.join("kestrel.log"),
    );
    // the heartbeat tells us where the link is
    gcs.wait("a HEARTBEAT", 30, &[&autopilot], |g| g.autopilot.is_some());
    assert_eq!(gcs.set_param("MPC_XY_P", 1.5, &[&autopilot]), 1.5);
    let saved = std::fs::read_to_string(&file).unwrap();
    assert!(saved.contains("MPC_XY_P = 1.5"), "{saved}");
    assert!(
        saved.contains("MPC_Z_P = 2.0"),
        "the file's own values stay: {saved}"
    );
    assert!(
        !saved.contains("KES_CTRL"),
        "--controller was saved: {saved}"
    );
    drop(autopilot);
}

/// The system id a `kestrel` started with `args` (and the parameter file `file`) heartbeats with.
fn heard_system_id(args: &[&str], file: Option<&str>) -> u8 {
    let dir = TempDir::new("sysid");
    let gcs_port = free_port();
    let mut gcs = Gcs::new(gcs_port);
    let mut cmd = autopilot_command(free_port(), gcs_port);
    cmd.args(args);
    if let Some(text) = file {
        let path = dir.join("params.toml");
        std::fs::write(&path, text).unwrap();
        cmd.arg("--params").arg(&path);
    }
    let autopilot = Proc::start(&mut cmd, dir.join("kestrel.log"));
    gcs.wait("a HEARTBEAT", 30, &[&autopilot], |g| g.autopilot.is_some());
    let id = gcs.system_id;
    drop(autopilot);
    id
}

#[test]
fn the_system_id_comes_from_sysid_then_mav_sys_id_then_the_instance() {
    assert_eq!(heard_system_id(&[], None), 1);
    assert_eq!(heard_system_id(&["--instance", "2"], None), 3);
    assert_eq!(
        heard_system_id(&["--instance", "2"], Some("MAV_SYS_ID = 9\n")),
        9
    );
    assert_eq!(
        heard_system_id(
            &["--instance", "2", "--sysid", "42"],
            Some("MAV_SYS_ID = 9\n")
        ),
        42
    );
}
