//! `pliant qbmove scan` and `pliant plant --serve-qbmove`.

use anyhow::{Context, Result};
use pliant_qbmove::emulator::{serve as serve_bus, Emulator, EmulatorClock, PlantPhysics};
use pliant_qbmove::firmware::{Device, DeviceConfig, EmulatedBus};
use pliant_qbmove::port::SerialPort;
use std::io::Write as _;
use std::path::Path;
use std::time::Duration;

/// Lists the devices on `port` (one JSON object per line).
pub fn scan(port: &Path, baud: u32, max_id: u8, timeout: Duration) -> Result<()> {
    let mut p = SerialPort::open(port, baud).with_context(|| format!("opening {}", port.display()))?;
    let found = pliant_qbmove::bus::scan(&mut p, 1..=max_id, timeout)?;
    for (id, info) in &found {
        let line = match info {
            Ok(i) => serde_json::json!({
                "id": id,
                "firmware": i.firmware,
                "max_stiffness_ticks": i.max_stiffness_ticks,
                "motors_enabled": i.motors_enabled,
            }),
            Err(why) => serde_json::json!({ "id": id, "info_error": why }),
        };
        println!("{line}");
    }
    eprintln!("{} device(s) answered on {} (ids 1..={max_id})", found.len(), port.display());
    Ok(())
}

/// Serves `config`'s simulated robot as emulated qbmoves (ids 1..=N) on a pseudo-terminal linked
/// at `link`, until Ctrl-C or SIGTERM.
pub fn serve(config: &Path, link: &Path, clock: pliant_fleet::actuators::Clock, pacing: bool) -> Result<()> {
    let e = pliant_experiment::load(config)?;
    let n = e.dof();
    if n > 255 {
        anyhow::bail!("{n} joints: one bus holds at most 255 devices");
    }
    let plant = pliant_sim::build_plant(&e.robot, e.grid.dt_s, e.integration)
        .with_context(|| format!("the robot of {}", config.display()))?;
    let physics =
        PlantPhysics::new(plant, &e.q0()).map_err(|why| anyhow::anyhow!("the robot at its start pose: {why}"))?;
    let devices = (1..=n as u8).map(|id| Device::new(DeviceConfig::new(id), 0.0)).collect();
    let emu_clock = match clock {
        pliant_fleet::actuators::Clock::Lockstep => EmulatorClock::Lockstep,
        pliant_fleet::actuators::Clock::Realtime => EmulatorClock::Realtime,
    };
    let served =
        serve_bus(Emulator::new(EmulatedBus::new(devices), physics, emu_clock), Some(link), e.grid.dt_s, pacing)
            .with_context(|| format!("serving an emulated bus at {}", link.display()))?;
    let target = std::fs::read_link(link).unwrap_or_default();
    println!(
        "qbmove emulator: {n} device(s), ids 1..={n}, on {} -> {} ({clock:?}, pacing {})",
        link.display(),
        target.display(),
        if pacing { "on" } else { "off" }
    );
    let _ = std::io::stdout().flush();
    let rt = crate::fleet_cmd::runtime()?;
    rt.block_on(async {
        let mut stop = crate::fleet_cmd::shutdown_on_signal();
        let _ = stop.changed().await;
    });
    let steps = served.lock().steps();
    let counts: Vec<_> = served.lock().bus().devices().iter().map(|d| (d.id(), d.counts(), d.powered())).collect();
    served.stop();
    eprintln!("qbmove emulator: stopped after {steps} physics periods");
    for (id, c, on) in counts {
        eprintln!(
            "  device {id}: motors {}, {} frames, {} SET_INPUTS, {} GET_MEASUREMENTS, {} bad checksums, {} watchdog expiries",
            if on { "on" } else { "off" },
            c.frames_for_me,
            c.set_inputs,
            c.get_measurements,
            c.bad_checksums,
            c.watchdog_expiries
        );
    }
    Ok(())
}
