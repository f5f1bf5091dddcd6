//! Round trips between two processes over zenoh on loopback: a plain zenoh ping-pong (zenoh crate
//! only) and the real joint agent's path, in one run (see `pliant_fleet::pingpong`). Prints
//! p50 / p99 / max in µs and the ratios of the agent path to the raw one.
//!
//! `cargo bench -p pliant-fleet --bench pingpong [-- --rounds N]`

use pliant_fleet::pingpong::{config, ping, pong};
use std::path::Path;
use zenoh::Wait;

fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let args: Vec<String> = std::env::args().collect();
    let exp1 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/exp1.toml");
    if let Some(i) = args.iter().position(|a| a == "--pong") {
        return Ok(pong(&args[i + 1], &pliant_experiment::load(&exp1)?, None)?);
    }
    let rounds: usize =
        args.iter().position(|a| a == "--rounds").and_then(|i| args.get(i + 1)?.parse().ok()).unwrap_or(20_000);
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = zenoh::open(config(Some(&endpoint), None)?).wait()?;
    let mut child = std::process::Command::new(std::env::current_exe()?).args(["--pong", &endpoint]).spawn()?;
    let result = ping(&session, &session, rounds);
    let _ = child.kill();
    let _ = child.wait();
    let (raw, agent) = result?;
    println!("zenoh round trips over loopback, {rounds} rounds each (µs)");
    println!(
        "  raw zenoh ping-pong, 64 B        p50 {:8.1}  p99 {:8.1}  max {:8.1}",
        raw.p50_us, raw.p99_us, raw.max_us
    );
    println!(
        "  agent path (Sensor -> Motor)     p50 {:8.1}  p99 {:8.1}  max {:8.1}",
        agent.p50_us, agent.p99_us, agent.max_us
    );
    println!(
        "  ratio agent / raw                p50 {:8.3}  p99 {:8.3}   (targets: <= 1.10, <= 1.25)",
        agent.p50_us / raw.p50_us,
        agent.p99_us / raw.p99_us
    );
    Ok(())
}
