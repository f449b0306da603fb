//! The autopilot the flags describe: its vehicle, its parameters (the file's, then the command
//! line's overrides) and its system id.

use std::path::Path;

use super::AutopilotArgs;
use crate::autopilot::Autopilot;
use crate::link::gcs::Persist;
use crate::model::Vehicle;
use crate::params::Params;

/// The parameter file's values (a missing file: the defaults, and it is created on the first
/// change).
fn load_params(path: &Path) -> Result<Params, String> {
    if path.exists() {
        Params::load(path)
    } else {
        Ok(Params::default())
    }
}

/// The autopilot the flags describe, and the parameter file's own values (what it persists:
/// without the command line's overrides).
pub fn build_autopilot(args: &AutopilotArgs) -> Result<(Autopilot, Option<Persist>), String> {
    let vehicle = match &args.vehicle {
        Some(p) => Vehicle::load(p).map_err(|e| e.to_string())?,
        None => Vehicle::draganflyer(),
    };
    let persist = match &args.params {
        Some(path) => Some(Persist {
            path: path.clone(),
            saved: load_params(path)?,
        }),
        None => None,
    };
    let mut params = persist
        .as_ref()
        .map_or_else(Params::default, |p| p.saved.clone());
    match args.controller.as_deref() {
        Some("pid") => params
            .set("KES_CTRL", 0.0)
            .map(|_| ())
            .map_err(|e| e.to_string())?,
        Some("lqr") => params
            .set("KES_CTRL", 1.0)
            .map(|_| ())
            .map_err(|e| e.to_string())?,
        Some(other) => return Err(format!("--controller {other}: give pid or lqr")),
        None => {}
    }
    if args.truth {
        params.set("KES_EST_SRC", 1.0).map_err(|e| e.to_string())?;
    }
    if !(args.rate.is_finite() && (100.0..=1000.0).contains(&args.rate)) {
        return Err(format!("--rate {}: must be in [100, 1000] Hz", args.rate));
    }
    // the state the flags set (the key itself is checked by `check_args`)
    let sign_cfg = match (&args.signing_key, args.require_signing) {
        (None, _) => crate::link::gcs::signing::CFG_OFF,
        (Some(_), false) => crate::link::gcs::signing::CFG_SIGNING,
        (Some(_), true) => crate::link::gcs::signing::CFG_REQUIRED,
    };
    params
        .set("MAV_SIGN_CFG", sign_cfg)
        .map_err(|e| e.to_string())?;
    let id = system_id(args, &params)?;
    params
        .set("MAV_SYS_ID", id as f32)
        .map_err(|e| e.to_string())?;
    let autopilot = Autopilot::new(vehicle, params, 1.0 / args.rate)?;
    Ok((autopilot, persist))
}

/// The system id: --sysid, else a MAV_SYS_ID the parameter file sets, else instance + 1 (so
/// instances stay apart, as PX4's SITL numbers them).
pub(super) fn system_id(args: &AutopilotArgs, file: &Params) -> Result<u8, String> {
    let from_file = file.get("MAV_SYS_ID") as u8;
    match args.sysid {
        Some(0 | 255) => Err("--sysid must be in 1..=254".into()),
        Some(id) => Ok(id),
        None if from_file != 1 => Ok(from_file),
        None => u8::try_from(u32::from(args.instance) + 1)
            .ok()
            .filter(|id| *id < 255)
            .ok_or_else(|| {
                format!(
                    "--instance {} needs --sysid (or MAV_SYS_ID in --params): the system id, \
                     instance + 1, must be at most 254",
                    args.instance
                )
            }),
    }
}
