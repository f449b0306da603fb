//! Finding the plant (firmware-sim) beside this executable, and building it with a nested
//! `cargo build -p firmware-sim` when `cargo run` built only kestrel or it is older than its
//! sources.

use std::path::{Path, PathBuf};
use std::process::Command;

/// firmware-sim beside this executable; built on the spot when `cargo run` built only kestrel.
pub(super) fn find_plant() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let dir = exe.parent().ok_or("no directory for this executable")?;
    let plant = dir.join("firmware-sim");
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").map(PathBuf::from);
    let built_at = std::fs::metadata(&plant).and_then(|m| m.modified()).ok();
    let stale = match (&manifest, built_at) {
        // started by cargo: a plant older than the sources would fly yesterday's physics
        (Some(root), Some(t)) => newest_source(root).is_some_and(|s| s > t),
        _ => false,
    };
    if built_at.is_some() && !stale {
        return Ok(plant);
    }
    // started by `cargo run`, which builds only kestrel: build the plant beside it. It reuses
    // kestrel's dependencies (same features: see Cargo.toml), so only the plant's own crates
    // compile.
    if let Ok(cargo) = std::env::var("CARGO") {
        let release = dir.file_name().is_some_and(|n| n == "release");
        let profile = if release { " --release" } else { "" };
        if stale {
            eprintln!("kestrel: the plant is older than its sources: rebuilding it");
        } else {
            eprintln!(
                "kestrel: building the plant (firmware-sim) once with `cargo build{profile} -p \
                 firmware-sim`: its own crates only, about {} s on 2 cores; later starts skip this",
                if release { 30 } else { 15 }
            );
        }
        let started = std::time::Instant::now();
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "-p", "firmware-sim"]);
        if release {
            cmd.arg("--release");
        }
        if let Some(root) = &manifest {
            cmd.current_dir(root);
        }
        let status = cmd.status().map_err(|e| format!("cannot run cargo: {e}"))?;
        if status.success() && plant.exists() {
            eprintln!(
                "kestrel: plant built in {:.0} s; starting it",
                started.elapsed().as_secs_f64()
            );
            return Ok(plant);
        }
    }
    Err(format!(
        "{} not found: build it with `cargo build --release --workspace`",
        plant.display()
    ))
}

/// When the newest file the plant is built from was written (the sources of both crates and
/// the manifests); None outside a checkout.
fn newest_source(root: &Path) -> Option<std::time::SystemTime> {
    fn walk(path: &Path, newest: &mut Option<std::time::SystemTime>) {
        let Ok(meta) = std::fs::metadata(path) else {
            return;
        };
        if meta.is_dir() {
            for entry in std::fs::read_dir(path).into_iter().flatten().flatten() {
                walk(&entry.path(), newest);
            }
        } else if let Ok(t) = meta.modified() {
            *newest = (*newest).max(Some(t));
        }
    }
    let mut newest = None;
    for part in [
        "src",
        "firmware-sim/src",
        "Cargo.toml",
        "Cargo.lock",
        "firmware-sim/Cargo.toml",
    ] {
        walk(&root.join(part), &mut newest);
    }
    newest
}
