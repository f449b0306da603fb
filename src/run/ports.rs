//! The port plan: every port instance i uses by default, computed here and nowhere else
//! (docs/PORTS-AND-MESSAGES.md, "Ports and ids"; python/kestrel_tools/harness/ports.py follows
//! the same rule), and the addresses a run uses once its flags have replaced some.
//!
//! Each kind of port has a block of [`BLOCK`] ports, base + i, and no block touches another,
//! so no port of one instance is a port of another. PX4's numbers stay where its users look
//! for them (4560+i, 5760+i, 14580+i, 18570+i, QGroundControl's 14550, MAVSDK's 14540+i for
//! PX4's own instances 0-9); MAVSDK's target of instance 10 and up would run into 14550 and
//! then into the API binds (14540+40 = 14580), so it moves to its own block, 15540+i.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};

use super::AutopilotArgs;

/// How many instances the plan has room for: 18570+i (the GCS binds) stops at 19410, where
/// the truth stream's block starts.
pub const BLOCK: u16 = 840;
/// The highest instance (above 253 only with --sysid or MAV_SYS_ID from the parameter file).
pub const MAX_INSTANCE: u16 = BLOCK - 1;
/// The instances that keep MAVSDK's 14540+i (PX4's own range: 14540+10 is 14550).
pub const PX4_API_INSTANCES: u16 = 10;

/// The plant's HIL port (PX4's simulator port).
pub const HIL_BASE: u16 = 4560;
/// The ground stations' TCP server (QGroundControl's and MAVProxy's tcp:5760).
pub const TCP_BASE: u16 = 5760;
/// QGroundControl's port: every instance's GCS stream goes there (told apart by system id).
pub const GCS_TARGET: u16 = 14550;
/// MAVSDK's port, for instances below [`PX4_API_INSTANCES`].
pub const API_TARGET_PX4_BASE: u16 = 14540;
/// MAVSDK's port for instances 10 and up: a block nothing else touches.
pub const API_TARGET_BASE: u16 = 15540;
/// The API link's own port (PX4's 14580+i: scripts talk to it from any port).
pub const API_BIND_BASE: u16 = 14580;
/// The GCS link's own port (PX4's 18570+i).
pub const GCS_BIND_BASE: u16 = 18570;
/// Where `kestrel sitl`'s plant streams ground truth (PX4's built-in simulator's 19410).
pub const TRUTH_BASE: u16 = 19410;

/// Every default port of one instance: where each side binds and where each stream goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PortPlan {
    /// The plant binds it; the autopilot sends there.
    pub hil: u16,
    pub gcs_bind: u16,
    /// The same for every instance: QGroundControl's.
    pub gcs_target: u16,
    pub api_bind: u16,
    pub api_target: u16,
    pub tcp: u16,
    /// The plant sends there; tools listen.
    pub truth: u16,
}

impl PortPlan {
    /// Instance i's plan; None above [`MAX_INSTANCE`].
    pub fn for_instance(i: u16) -> Option<Self> {
        if i > MAX_INSTANCE {
            return None;
        }
        let api_target = if i < PX4_API_INSTANCES {
            API_TARGET_PX4_BASE + i
        } else {
            API_TARGET_BASE + i
        };
        Some(Self {
            hil: HIL_BASE + i,
            gcs_bind: GCS_BIND_BASE + i,
            gcs_target: GCS_TARGET,
            api_bind: API_BIND_BASE + i,
            api_target,
            tcp: TCP_BASE + i,
            truth: TRUTH_BASE + i,
        })
    }

    /// The ports that are this instance's alone (all but the shared GCS target), named.
    pub fn own_ports(&self) -> [(&'static str, u16); 6] {
        [
            ("hil", self.hil),
            ("gcs_bind", self.gcs_bind),
            ("api_bind", self.api_bind),
            ("api_target", self.api_target),
            ("tcp", self.tcp),
            ("truth", self.truth),
        ]
    }
}

/// A port on 127.0.0.1, where every default address is.
pub fn loopback(port: u16) -> SocketAddr {
    SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port)
}

/// The addresses a run uses: the plan's, each replaced by its flag when one is given.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Addresses {
    pub instance: u16,
    pub hil: SocketAddr,
    pub gcs_bind: SocketAddr,
    pub gcs_target: SocketAddr,
    pub api_bind: SocketAddr,
    pub api_target: SocketAddr,
    /// None: `--tcp-gcs none`.
    pub tcp: Option<SocketAddr>,
    /// Given by `--tcp-gcs` (must open), not the plan's (taken: a warning, no TCP link).
    pub tcp_explicit: bool,
    /// The plan's truth address (`kestrel sitl --truth-addr` replaces it there).
    pub truth: SocketAddr,
}

impl Addresses {
    /// The addresses of `args` (an instance above [`MAX_INSTANCE`], or a `--tcp-gcs` that is
    /// no address: refused).
    pub fn of(args: &AutopilotArgs) -> Result<Self, String> {
        let i = args.instance;
        let plan = PortPlan::for_instance(i).ok_or_else(|| too_high(i))?;
        let (tcp, tcp_explicit) = match args.tcp_gcs.as_deref() {
            Some("none") => (None, true),
            Some(a) => (
                Some(
                    a.parse::<SocketAddr>()
                        .map_err(|_| format!("--tcp-gcs must be host:port or none, got {a}"))?,
                ),
                true,
            ),
            None => (Some(loopback(plan.tcp)), false),
        };
        Ok(Self {
            instance: i,
            hil: args.hil.unwrap_or(loopback(plan.hil)),
            gcs_bind: args.gcs_bind.unwrap_or(loopback(plan.gcs_bind)),
            gcs_target: args.gcs.unwrap_or(loopback(plan.gcs_target)),
            api_bind: args.api_bind.unwrap_or(loopback(plan.api_bind)),
            api_target: args.api.unwrap_or(loopback(plan.api_target)),
            tcp,
            tcp_explicit,
            truth: loopback(plan.truth),
        })
    }

    /// The plan as the console shows it at start; `truth`: `kestrel sitl`'s truth stream.
    pub fn describe(&self, truth: Option<&str>) -> String {
        let tcp = self.tcp.map_or("none".to_string(), |a| a.to_string());
        let mut text = format!(
            "ports of instance {}: HIL {}, GCS {} -> {}, API {} -> {}, TCP {tcp}",
            self.instance, self.hil, self.gcs_bind, self.gcs_target, self.api_bind, self.api_target,
        );
        if let Some(t) = truth {
            text.push_str(&format!(", truth -> {t}"));
        }
        text
    }

    /// `kestrel ports`: the same as JSON, every address a string (TCP null for none).
    pub fn json(&self) -> String {
        let tcp = self.tcp.map_or("null".to_string(), |a| format!("\"{a}\""));
        format!(
            "{{\"instance\": {}, \"hil\": \"{}\", \"gcs_bind\": \"{}\", \"gcs_target\": \"{}\", \
             \"api_bind\": \"{}\", \"api_target\": \"{}\", \"tcp\": {tcp}, \"truth\": \"{}\"}}",
            self.instance,
            self.hil,
            self.gcs_bind,
            self.gcs_target,
            self.api_bind,
            self.api_target,
            self.truth
        )
    }
}

/// The refusal of an instance the plan has no room for.
pub(crate) fn too_high(i: u16) -> String {
    format!(
        "--instance must be at most {MAX_INSTANCE} (the port plan has {BLOCK} ports of each \
         kind), got {i}"
    )
}

/// `kestrel ports`: the addresses the flags give, as JSON on stdout.
pub fn print_ports(args: &AutopilotArgs) -> Result<(), super::Failure> {
    let addresses = Addresses::of(args).map_err(super::Failure::Usage)?;
    println!("{}", addresses.json());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn plan(i: u16) -> PortPlan {
        PortPlan::for_instance(i).unwrap()
    }

    #[test]
    fn no_port_of_one_instance_is_a_port_of_another_and_none_but_the_gcs_stream_is_14550() {
        // every port of every instance, with who uses it: each may appear once
        let mut owner: HashMap<u16, (u16, &str)> = HashMap::new();
        for i in 0..=MAX_INSTANCE {
            let p = plan(i);
            assert_eq!(p.gcs_target, GCS_TARGET, "instance {i}");
            for (kind, port) in p.own_ports() {
                assert_ne!(
                    port, GCS_TARGET,
                    "instance {i}'s {kind} is QGroundControl's"
                );
                if let Some(other) = owner.insert(port, (i, kind)) {
                    panic!("port {port}: instance {i}'s {kind} and instance {other:?}");
                }
            }
        }
        assert_eq!(owner.len(), 6 * BLOCK as usize);
        assert_eq!(PortPlan::for_instance(MAX_INSTANCE + 1), None);
        assert_eq!(PortPlan::for_instance(u16::MAX), None);
    }

    #[test]
    fn instances_40_apart_and_instance_10_no_longer_collide() {
        // the old plan: instance i's API target 14540+i was instance (i-40)'s API bind, and
        // instance 10's was 14550
        for (a, b) in [(0, 40), (201, 241), (799, 839)] {
            assert_ne!(plan(b).api_target, plan(a).api_bind, "{a} and {b}");
            assert_ne!(plan(a).api_target, plan(b).api_bind, "{a} and {b}");
        }
        assert_ne!(plan(10).api_target, GCS_TARGET);
        assert_eq!(plan(10).api_target, 15550);
        assert_eq!(plan(241).api_target, 15781);
    }

    #[test]
    fn px4_s_instances_keep_today_s_numbers() {
        for i in 0..PX4_API_INSTANCES {
            assert_eq!(
                plan(i),
                PortPlan {
                    hil: 4560 + i,
                    gcs_bind: 18570 + i,
                    gcs_target: 14550,
                    api_bind: 14580 + i,
                    api_target: 14540 + i,
                    tcp: 5760 + i,
                    truth: 19410 + i,
                }
            );
        }
        // and every instance keeps its binds, TCP and truth ports
        let p = plan(MAX_INSTANCE);
        assert_eq!((p.hil, p.gcs_bind, p.api_bind), (5399, 19409, 15419));
        assert_eq!((p.tcp, p.truth, p.api_target), (6599, 20249, 16379));
    }
}
