//! Benchmark and soak of the flight envelope: many more random command sequences than the
//! property test (`tests/flight_envelope.rs`, whose generator, flight and invariants it shares
//! through `tests/envelope/`, and whose fixed seed it starts from: its first sequences are the
//! test's), flown on every core. Prints "N sequences in T s: X sequences/s (Y simulated s/s)",
//! then each invariant that failed, by kind (the mode it happened in, what exceeded
//! what), with how often and its first sequence, and exits 1 if any did.
//!
//! `cargo bench -p firmware-sim --bench envelope` (2000 sequences); `-- N` for another count,
//! `-- N --shrink` to shrink the first failure of each kind as the test would (slower).

#[path = "../tests/envelope/mod.rs"]
mod envelope;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use envelope::{Case, Invariant, Violation};
use proptest::strategy::{Strategy, ValueTree};
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

/// The property test's seed and sequence length.
const SEED: [u8; 32] = *b"kestrel flight envelope, issue18";
const MAX_STEPS: usize = 8;
/// Shrinking runs per invariant at most.
const SHRINK_RUNS: u32 = 300;

fn runner() -> TestRunner {
    let config = Config {
        rng_algorithm: RngAlgorithm::ChaCha,
        failure_persistence: None,
        ..Config::default()
    };
    TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &SEED))
}

/// The first `n` cases of the seed, in the order the test draws them.
fn trees(n: usize) -> Vec<Box<dyn ValueTree<Value = Case>>> {
    let mut runner = runner();
    let strategy = envelope::cases(MAX_STEPS);
    (0..n)
        .map(|_| Box::new(strategy.new_tree(&mut runner).expect("a case")) as Box<_>)
        .collect()
}

/// Shrinks `tree` while the flight still breaks `invariant` the same way (`kind`, its
/// signature), as proptest does (simplify on a failure, complicate on a pass): the smallest case
/// found and its violation.
fn shrink(
    mut tree: Box<dyn ValueTree<Value = Case>>,
    invariant: Invariant,
    kind: &str,
    first: Violation,
) -> (Case, Violation, u32) {
    let mut best = (tree.current(), first);
    let mut runs = 0;
    if !tree.simplify() {
        return (best.0, best.1, runs);
    }
    while runs < SHRINK_RUNS {
        runs += 1;
        let case = tree.current();
        let more = match envelope::fly(&case) {
            Err(v) if v.invariant == invariant && v.signature == kind => {
                best = (case, *v);
                tree.simplify()
            }
            _ => tree.complicate(),
        };
        if !more {
            break;
        }
    }
    (best.0, best.1, runs)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(2000);
    let shrinking = args.iter().any(|a| a == "--shrink");
    // a panic is a violation, reported below: one line here, not a backtrace per sequence
    std::panic::set_hook(Box::new(|info| {
        let at = info
            .location()
            .map(|l| format!("{}:{}", l.file(), l.line()))
            .unwrap_or_default();
        eprintln!("  (a flight panicked at {at})");
    }));

    let cases: Vec<Case> = trees(n).iter().map(|t| t.current()).collect();
    let threads = std::thread::available_parallelism().map_or(1, |p| p.get());
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::with_capacity(n));
    let start = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(case) = cases.get(k) else { break };
                let r = envelope::fly(case);
                results.lock().unwrap().push((k, r));
            });
        }
    });
    let wall = start.elapsed().as_secs_f64();
    let mut results = results.into_inner().unwrap();
    results.sort_by_key(|(k, _)| *k);
    let simulated: f64 = results
        .iter()
        .map(|(_, r)| match r {
            Ok(f) => f.simulated,
            Err(v) => v.at,
        })
        .sum();
    println!(
        "{n} sequences in {wall:.1} s: {:.1} sequences/s ({:.0} simulated s/s) on {threads} threads",
        n as f64 / wall,
        simulated / wall
    );

    // grouped by invariant and kind (the mode, what exceeded what)
    let mut failed: BTreeMap<(Invariant, &str), Vec<(usize, &Violation)>> = BTreeMap::new();
    for (k, r) in &results {
        if let Err(v) = r {
            failed
                .entry((v.invariant, v.signature.as_str()))
                .or_default()
                .push((*k, v));
        }
    }
    if failed.is_empty() {
        println!("every invariant held");
        return;
    }
    let total: usize = failed.values().map(Vec::len).sum();
    println!("{total} of {n} sequences left the flight envelope:");
    for ((invariant, kind), list) in &failed {
        println!(
            "  {invariant:?} ({kind}): {} sequences, first #{}",
            list.len(),
            list[0].0 + 1
        );
    }
    for ((invariant, kind), list) in &failed {
        let (k, v) = list[0];
        println!(
            "\n== {invariant:?} ({kind}): {} sequences; the first, #{} (the test's {}th):\n{}\n{v}",
            list.len(),
            k + 1,
            k + 1,
            cases[k]
        );
    }
    if shrinking {
        let mut trees: Vec<_> = trees(n).into_iter().map(Some).collect();
        for ((invariant, kind), list) in &failed {
            let (k, v) = list[0];
            let tree = trees[k].take().expect("one tree per case");
            let (case, v, runs) = shrink(tree, *invariant, kind, v.clone());
            println!("\n== {invariant:?} ({kind}) shrunk in {runs} runs:{case:?}\n{v}");
        }
    }
    std::process::exit(1);
}
