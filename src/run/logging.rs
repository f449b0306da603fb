//! The console's log: one line per event, for both commands.

/// The console: one line per event, `kestrel LEVEL message`; level from RUST_LOG, else -v.
pub fn init_logging(verbose: u8) {
    use std::io::Write;
    let level = match verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(level))
        .format(|buf, record| writeln!(buf, "kestrel {:5} {}", record.level(), record.args()))
        .init();
}
