//! `pliant bench --qbmove`: the qbmove bus owner's tick (every SET_INPUTS, then every
//! GET_MEASUREMENTS and its reply) over an emulated bus on a pseudo-terminal with 2 Mbaud wire
//! pacing on, beside the wire's floor (bytes x 5 us) and the qbrobotics ROS stack's default rate.
//!
//! Two figures per bus: the tick's duration run back to back (p50, p99, max: the rate the bus
//! can sustain), and ticks paced at a target rate on the wall clock (ticks that overran their
//! period). The emulator runs in this process (its own thread) with lockstep physics, so each
//! tick also steps the simulated robot once.

use anyhow::{Context, Result};
use pliant_model::actuator::Actuator;
use pliant_qbmove::bus::{BusOptions, QbmoveBus};
use pliant_qbmove::emulator::{serve, Emulator, EmulatorClock, PlantPhysics};
use pliant_qbmove::firmware::{Device, DeviceConfig, EmulatedBus};
use pliant_qbmove::port::SerialPort;
use std::path::Path;
use std::time::{Duration, Instant};

/// Bytes on the wire per device per tick: SET_INPUTS (10), GET_MEASUREMENTS (6) and its reply (11).
const BYTES_PER_DEVICE: usize = 10 + 6 + 11;
/// The qbrobotics ROS stack's default control period (`qb_device_control`'s `control_duration`).
const ROS_DEFAULT_HZ: f64 = 100.0;

/// One bus of `config`'s robot: back-to-back ticks, then ticks paced at `rate_hz`.
fn bench_bus(config: &Path, rate_hz: f64, ticks: usize) -> Result<()> {
    let e = pliant_experiment::load(config)?;
    let n = e.dof();
    let plant = pliant_sim::build_plant(&e.robot, e.grid.dt_s, e.integration)?;
    let physics = PlantPhysics::new(plant, &e.q0()).map_err(|w| anyhow::anyhow!("{w}"))?;
    let devices = (1..=n as u8).map(|id| Device::new(DeviceConfig::new(id), 0.0)).collect();
    let served =
        serve(Emulator::new(EmulatedBus::new(devices), physics, EmulatorClock::Lockstep), None, e.grid.dt_s, true)
            .context("an emulated bus")?;
    let port = SerialPort::open(served.path(), 2_000_000)?;
    let mut opts = BusOptions::new((1..=n as u8).collect(), 1.0 / rate_hz);
    opts.pace = false;
    let mut bus = QbmoveBus::open(port, opts)?;
    let q0 = e.q0();
    bus.prepare(&q0, 0)?;
    let d = vec![0.0; n];
    let mut q = vec![0.0; n];
    let mut tick = |bus: &mut QbmoveBus<SerialPort>, k: usize| -> Result<f64> {
        let r: Vec<f64> = q0.iter().map(|q| q + 0.05 * (k as f64 * 0.01).sin()).collect();
        let t0 = Instant::now();
        bus.command(&r, &d)?;
        bus.read_joints(&mut q)?;
        Ok(t0.elapsed().as_secs_f64() * 1e6)
    };
    let mut free = Vec::with_capacity(ticks);
    for k in 0..ticks {
        free.push(tick(&mut bus, k)?);
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut paced = Vec::with_capacity(ticks);
    let t0 = Instant::now() + Duration::from_millis(5);
    let mut late_starts = 0;
    for k in 0..ticks {
        let due = t0 + period * k as u32;
        pliant_fleet::rt::sleep_until(due);
        if Instant::now() > due + period {
            late_starts += 1;
        }
        paced.push(tick(&mut bus, ticks + k)?);
    }
    let period_us = period.as_secs_f64() * 1e6;
    let overruns = paced.iter().filter(|t| **t > period_us).count();
    let floor_us = (BYTES_PER_DEVICE * n) as f64 * 5.0;
    let [p50, p99, max] = pliant_node::plant::percentiles(free);
    let [pp50, pp99, pmax] = pliant_node::plant::percentiles(paced);
    let c = bus.counts();
    println!("{n} device(s), {} ({ticks} ticks each, 2 Mbaud pacing on):", config.display());
    println!(
        "  wire floor      {floor_us:.0} us a tick ({} bytes x 5 us): at most {:.0} Hz",
        BYTES_PER_DEVICE * n,
        1e6 / floor_us
    );
    println!(
        "  back to back    p50 {p50:.0} us, p99 {p99:.0} us, max {max:.0} us: {:.0} Hz at p50 ({:.2}x the floor; {:.1}x ROS's default {ROS_DEFAULT_HZ:.0} Hz)",
        1e6 / p50,
        p50 / floor_us,
        1e6 / p50 / ROS_DEFAULT_HZ
    );
    println!(
        "  paced {rate_hz:.0} Hz    p50 {pp50:.0} us, p99 {pp99:.0} us, max {pmax:.0} us; {overruns} of {ticks} ticks overran the {period_us:.0} us period, {late_starts} started a period late"
    );
    println!(
        "  link            {} unanswered reads, {} retries, {} bad checksums",
        c.unanswered, c.retries, c.bad_checksums
    );
    bus.shutdown()?;
    served.stop();
    Ok(())
}

pub fn run(configs: &Path, quick: bool) -> Result<()> {
    let ticks = if quick { 500 } else { 5000 };
    bench_bus(&configs.join("exp1.toml"), 1000.0, ticks)?;
    bench_bus(&configs.join("exp2-3dof.toml"), 500.0, ticks)?;
    bench_bus(&configs.join("exp2-3dof.toml"), 1000.0, ticks)?;
    Ok(())
}
