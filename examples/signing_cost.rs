//! What MAVLink 2 signing costs per message (issue 20): building a frame unsigned and signed,
//! and the door a received frame passes (unsigned, signed and checked with its replay entry),
//! for a HEARTBEAT and an ATTITUDE. No criterion: N iterations timed, the best of 5 rounds.
//!
//! cargo run --release --example signing_cost [-- N]

use std::hint::black_box;
use std::time::Instant;

use kestrel::link::codec::{frame_v2, header, sign_frame};
use kestrel::link::gcs::signing::{wall_timestamp, LinkSigning, SecretKey, Shared, SigningConfig};
use mavlink::dialects::common::*;

/// The best of 5 rounds of `n` calls of `f`, µs per call.
fn per_call(n: usize, mut f: impl FnMut(usize)) -> f64 {
    (0..5)
        .map(|_| {
            let t = Instant::now();
            for i in 0..n {
                f(i);
            }
            t.elapsed().as_secs_f64() * 1e6 / n as f64
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(100_000);
    let key = SecretKey([0x5a; 32]);
    let dir = std::env::temp_dir().join(format!("kestrel-signing-cost-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let shared = |require| {
        Shared::new(&SigningConfig {
            key_path: dir.join("signing.key"),
            key: key.clone(),
            require,
        })
    };
    let messages = [
        (
            "HEARTBEAT",
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                ..HEARTBEAT_DATA::default()
            }),
        ),
        (
            "ATTITUDE",
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: 123_456,
                roll: 0.1,
                pitch: -0.05,
                yaw: 1.2,
                rollspeed: 0.01,
                pitchspeed: 0.02,
                yawspeed: -0.03,
            }),
        ),
    ];
    println!("µs per message, best of 5 rounds of {n}:");
    for (name, msg) in &messages {
        let sender = LinkSigning::new(shared(true), 0);
        let unsigned = per_call(n, |i| {
            black_box(frame_v2(header(1, 1, i as u8), black_box(msg)));
        });
        let signed = per_call(n, |i| {
            let mut raw = frame_v2(header(1, 1, i as u8), black_box(msg));
            sender.sign(&mut raw);
            black_box(raw);
        });
        // frames as a ground station signs them, each with a newer timestamp (none is a replay)
        let t0 = wall_timestamp(std::time::SystemTime::now());
        let frames: Vec<Vec<u8>> = (0..5 * n)
            .map(|i| {
                let mut raw = frame_v2(header(255, 190, i as u8), msg);
                sign_frame(&mut raw, &key, 1, t0 + i as u64);
                raw.raw_bytes().to_vec()
            })
            .collect();
        let plain = frame_v2(header(255, 190, 0), msg).raw_bytes().to_vec();
        let mut door = LinkSigning::new(shared(false), 0);
        let unsigned_door = per_call(n, |_| {
            black_box(door.door(black_box(&plain), t0));
        });
        let mut round = 0;
        let verify = per_call(n, |i| {
            if i == 0 {
                round += 1;
            }
            black_box(door.door(black_box(&frames[(round - 1) * n + i]), t0));
        });
        println!(
            "  {name:9}  frame {unsigned:.3}, frame + sign {signed:.3} (signing {:.3}); \
             door unsigned {unsigned_door:.3}, door signed (verify + replay) {verify:.3}",
            signed - unsigned
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
