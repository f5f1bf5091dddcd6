//! `pliant bench --record SECONDS`: the recorder's figures on a simulated Delta robot taught by
//! the scripted hand (configs/teach.toml, configs/teach/hand.csv played forth and back for the
//! whole take): real router, plant and agent processes over zenoh on loopback, and `pliant record`
//! as its own process. Prints the samples per joint, the ones missing, the ticks without a row and
//! the recorder's CPU time as a share of one core (its own `getrusage`, so the other processes on
//! the machine do not count against it).

use anyhow::{bail, Context, Result};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The children, killed when dropped.
struct Nodes(Vec<Child>);

impl Drop for Nodes {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The hand path played forth and back until `seconds` are covered (no jump between the plays).
fn looping_hand(path: &Path, seconds: f64) -> Result<String> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let hand = pliant_sim::HandPath::from_csv(&text).with_context(|| format!("the hand path {}", path.display()))?;
    let (t_s, p_m) = hand.samples();
    let rows: Vec<[f64; 4]> = t_s.iter().zip(p_m).map(|(t, p)| [*t, p[0], p[1], p[2]]).collect();
    let duration = hand.duration_s();
    let mut out = String::from("t_s,x_m,y_m,z_m\n");
    let (mut offset, mut forward) = (0.0, true);
    while offset < seconds + 10.0 {
        let ordered: Box<dyn Iterator<Item = &[f64; 4]>> =
            if forward { Box::new(rows.iter()) } else { Box::new(rows.iter().rev()) };
        for (k, r) in ordered.enumerate() {
            if k == 0 && offset > 0.0 {
                continue;
            }
            let t = if forward { r[0] - rows[0][0] } else { rows[rows.len() - 1][0] - r[0] };
            out.push_str(&format!("{:.3},{},{},{}\n", offset + t, r[1], r[2], r[3]));
        }
        offset += duration;
        forward = !forward;
    }
    Ok(out)
}

pub fn run(configs: &Path, seconds: f64) -> Result<()> {
    let exe = std::env::current_exe().context("locating the pliant binary")?;
    let config = configs.join("teach.toml");
    let dir = tempfile::tempdir().context("a temporary folder")?;
    let hand = dir.path().join("hand.csv");
    std::fs::write(&hand, looping_hand(&configs.join("teach/hand.csv"), seconds)?)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let spawn = |args: &[&str]| -> Result<Child> {
        Command::new(&exe).args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().context("starting a node")
    };
    let config_s = config.to_str().context("a UTF-8 config path")?;
    let hand_s = hand.to_str().context("a UTF-8 path")?;
    let mut nodes = Nodes(vec![spawn(&["router", "--listen", &endpoint])?]);
    std::thread::sleep(Duration::from_millis(300));
    let common = ["--fleet", "bench-record", "--connect", &endpoint];
    // The bench's own nodes on loopback, behind its own router.
    let node = ["--fleet", "bench-record", "--connect", &endpoint, "--insecure"];
    let mut plant = vec!["plant", config_s, "--clock", "realtime", "--hand", hand_s];
    plant.extend(node);
    nodes.0.push(spawn(&plant)?);
    for j in ["0", "1", "2"] {
        let mut agent = vec!["agent", config_s, "--joint", j];
        agent.extend(node);
        nodes.0.push(spawn(&agent)?);
    }
    let take = dir.path().join("take.mcap");
    let secs = seconds.to_string();
    eprintln!("bench --record: recording {seconds} s of the scripted hand on {}", config.display());
    let out = Command::new(&exe)
        .args([
            "record",
            "--config",
            config_s,
            "--out",
            take.to_str().context("a UTF-8 path")?,
            "--seconds",
            &secs,
            "-q",
        ])
        .args(common)
        .stderr(Stdio::inherit())
        .output()
        .context("running pliant record")?;
    drop(nodes);
    if !out.status.success() {
        bail!("pliant record failed ({})", out.status);
    }
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).context("pliant record's summary")?;
    println!("recorder, 3 joints at 1 kHz for {seconds} s (real processes over zenoh on loopback):");
    println!("  samples per joint        {}", s["samples_per_joint"]);
    println!("  missing per joint        {}", s["missing_per_joint"]);
    println!("  ticks without a row      {}", s["ticks_without_row"]);
    println!("  rows cut at the stop     {}", s["rows_cut_at_stop"]);
    println!("  rows written (trimmed)   {}", s["rows_written"]);
    println!("  take size                {:.1} MB", s["bytes"].as_f64().unwrap_or(f64::NAN) / 1e6);
    println!(
        "  recorder CPU             {:.2} s over {:.1} s: {:.2} % of one core (target < 5 %)",
        s["cpu_s"].as_f64().unwrap_or(f64::NAN),
        s["wall_s"].as_f64().unwrap_or(f64::NAN),
        100.0 * s["cpu_share_of_one_core"].as_f64().unwrap_or(f64::NAN)
    );
    Ok(())
}
