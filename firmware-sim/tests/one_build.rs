//! One build: `cargo run --release -- sitl` builds kestrel alone, then kestrel builds the plant
//! with `cargo build -p firmware-sim`. That second build reuses every shared dependency only if
//! Cargo resolves each one with the same features for `-p kestrel` as for `-p firmware-sim`;
//! otherwise mavlink, nalgebra and kestrel itself are compiled a second time (issue 6, item 5).

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Every package of `cargo tree -p package` (normal and build dependencies, as built for the
/// host), with its feature sets (a package built for the target and for build scripts may
/// have two).
fn resolved(package: &str) -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["tree", "--offline", "--locked", "-p", package])
        .args(["-e", "normal,build", "--prefix", "none", "-f", "{p}|{f}"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree -p {package}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut packages = BTreeMap::<String, BTreeSet<String>>::new();
    for line in String::from_utf8(out.stdout).unwrap().lines() {
        let Some((p, f)) = line.trim_end_matches(" (*)").split_once('|') else {
            continue;
        };
        // "name v1.2.3 (/path)" for workspace members: keep "name v1.2.3"
        let p: Vec<&str> = p.split_whitespace().take(2).collect();
        packages.entry(p.join(" ")).or_default().insert(f.into());
    }
    packages
}

#[test]
fn kestrel_alone_and_the_plant_resolve_shared_dependencies_alike() {
    let kestrel = resolved("kestrel");
    let plant = resolved("firmware-sim");
    assert!(
        kestrel.contains_key("kestrel v0.1.0") && kestrel.len() > 20,
        "{kestrel:?}"
    );
    let differ: Vec<String> = kestrel
        .iter()
        .filter_map(|(p, f)| {
            let g = plant.get(p)?;
            (f != g).then(|| format!("{p}: {f:?} for kestrel, {g:?} for firmware-sim"))
        })
        .collect();
    assert!(
        differ.is_empty(),
        "the nested build of firmware-sim would compile these (and all that depends on them) \
         again; align their features in Cargo.toml:\n{}",
        differ.join("\n")
    );
}
