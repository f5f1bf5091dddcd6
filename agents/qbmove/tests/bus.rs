//! The bus owner against emulated qbmoves on a real pseudo-terminal: start-up, trials, a silent
//! device, garbage on the line, a wrong id, the watchdog and the emergency stop.
#![allow(clippy::unwrap_used)]

use pliant_model::actuator::{Actuator, ActuatorError};
use pliant_qbmove::bus::{scan, BusError, BusOptions, QbmoveBus};
use pliant_qbmove::emulator::{serve, Emulator, EmulatorClock, Physics, Served};
use pliant_qbmove::firmware::{Device, DeviceConfig, EmulatedBus};
use pliant_qbmove::port::{Port, SerialPort};
use std::sync::atomic::Ordering;
use std::time::Duration;

const DT: f64 = 0.001;

/// Each shaft follows the mean of its motors with a 20 ms lag.
#[derive(Debug)]
struct Lag {
    motors: Vec<[f64; 2]>,
    shaft: Vec<f64>,
}

impl Physics for Lag {
    fn dof(&self) -> usize {
        self.shaft.len()
    }
    fn step(&mut self, targets: &[Option<[f64; 2]>]) -> Result<(), String> {
        for (i, t) in targets.iter().enumerate() {
            if let Some(t) = t {
                self.motors[i] = *t;
            }
            let goal = 0.5 * (self.motors[i][0] + self.motors[i][1]);
            self.shaft[i] += (goal - self.shaft[i]) * DT / 0.02;
        }
        Ok(())
    }
    fn motors_rad(&self, i: usize) -> [f64; 2] {
        self.motors[i]
    }
    fn shaft_rad(&self, i: usize) -> f64 {
        self.shaft[i]
    }
}

fn emulated(ids: &[u8], clock: EmulatorClock, configure: impl Fn(&mut DeviceConfig)) -> Served<Lag> {
    let devices = ids
        .iter()
        .map(|id| {
            let mut c = DeviceConfig::new(*id);
            configure(&mut c);
            Device::new(c, 0.0)
        })
        .collect();
    let n = ids.len();
    let physics = Lag { motors: vec![[0.0; 2]; n], shaft: vec![0.0; n] };
    serve(Emulator::new(EmulatedBus::new(devices), physics, clock), None, DT, false).unwrap()
}

fn options(ids: &[u8]) -> BusOptions {
    let mut o = BusOptions::new(ids.to_vec(), DT);
    o.pace = false;
    o.read_timeout = Duration::from_millis(20);
    o.max_motor_speed_rad_per_s = 20.0;
    o
}

fn open(served: &Served<Lag>, ids: &[u8]) -> QbmoveBus<SerialPort> {
    let port = SerialPort::open(served.path(), 2_000_000).unwrap();
    QbmoveBus::open(port, options(ids)).unwrap()
}

#[test]
fn start_up_reads_every_device_and_leaves_the_motors_off() {
    let served = emulated(&[1, 2, 5], EmulatorClock::Lockstep, |c| {
        if c.id == 5 {
            c.resolutions = [3, 3, 3];
        }
    });
    let bus = open(&served, &[1, 2, 5]);
    let devices = bus.devices();
    assert_eq!(devices.len(), 3);
    assert_eq!(devices[0].info.max_stiffness_ticks, 3000);
    // 3000 ticks at res 1 and 6000 >> 3 = 750 at res 3 are the same angle.
    assert!((devices[0].max_stiffness_rad - 3000.0 * std::f64::consts::PI / 16384.0).abs() < 1e-12);
    assert!((devices[2].max_stiffness_rad - devices[0].max_stiffness_rad).abs() < 1e-12);
    assert_eq!(devices[2].params.resolutions[0].get(), 3);
    assert!(!bus.motors_on());
    assert!(served.lock().bus().devices().iter().all(|d| !d.powered()));
}

#[test]
fn scan_lists_the_devices_on_the_bus() {
    let served = emulated(&[1, 2, 5], EmulatorClock::Lockstep, |_| {});
    let mut port = SerialPort::open(served.path(), 2_000_000).unwrap();
    let found = scan(&mut port, 1..=8, Duration::from_millis(10)).unwrap();
    let ids: Vec<u8> = found.iter().map(|(id, _)| *id).collect();
    assert_eq!(ids, [1, 2, 5]);
    assert_eq!(found[2].1.as_ref().unwrap().firmware, "QBADV v6.1.2");
}

#[test]
fn a_wrong_id_is_refused_at_start_up() {
    let served = emulated(&[1, 2], EmulatorClock::Lockstep, |_| {});
    let port = SerialPort::open(served.path(), 2_000_000).unwrap();
    match QbmoveBus::open(port, options(&[1, 9])) {
        Err(BusError::Silent { id: 9, what: "PING" }) => {}
        other => panic!("{other:?}"),
    }
    let port = SerialPort::open(served.path(), 2_000_000).unwrap();
    assert!(matches!(QbmoveBus::open(port, options(&[1, 0])), Err(BusError::Options { what: "ids", .. })));
}

#[test]
fn a_second_owner_of_the_port_is_refused() {
    let served = emulated(&[1], EmulatorClock::Lockstep, |_| {});
    let _first = SerialPort::open(served.path(), 2_000_000).unwrap();
    let err = SerialPort::open(served.path(), 2_000_000).unwrap_err();
    assert!(err.to_string().contains("in use"), "{err}");
}

#[test]
fn prepare_switches_on_only_near_the_start_then_ramps_there() {
    let served = emulated(&[1, 2], EmulatorClock::Lockstep, |_| {});
    let mut bus = open(&served, &[1, 2]);
    match bus.prepare(&[0.9, 0.0], 0) {
        Err(ActuatorError::Fault { joint: Some(0), message }) => {
            assert!(message.contains("move it closer"), "{message}")
        }
        other => panic!("{other:?}"),
    }
    assert!(served.lock().bus().devices().iter().all(|d| !d.powered()), "refused: the motors stay off");
    bus.prepare(&[0.3, -0.2], 0).unwrap();
    assert!(served.lock().bus().devices().iter().all(|d| d.powered()));
    let mut q = [0.0; 2];
    bus.read_joints(&mut q).unwrap();
    assert!((q[0] - 0.3).abs() <= 0.02 && (q[1] + 0.2).abs() <= 0.02, "{q:?}");
    // The ramp ran at 0.5 rad/s: at least 0.3 / 0.5 s of periods.
    assert!(served.lock().steps() >= 600, "{}", served.lock().steps());
}

#[test]
fn a_tick_sends_the_references_within_the_devices_limits() {
    let served = emulated(&[1], EmulatorClock::Lockstep, |_| {});
    let mut bus = open(&served, &[1]);
    bus.prepare(&[0.0], 0).unwrap();
    let steps = served.lock().steps();
    // d beyond the max stiffness (0.575 rad) is capped; the step is within the rate limit.
    bus.command(&[0.01], &[2.0]).unwrap();
    let mut q = [0.0];
    bus.read_joints(&mut q).unwrap();
    assert_eq!(served.lock().steps(), steps + 1, "lockstep: one period per tick");
    assert_eq!(bus.altered_commands(), 1);
    let t = served.lock().bus().devices()[0].motor_targets_rad().unwrap();
    // 20 rad/s x 1 ms from the start pose.
    assert!((t[0] - 0.02).abs() < 1e-3 && (t[1] + 0.02).abs() < 1e-3, "{t:?}");
    for _ in 0..200 {
        bus.command(&[0.01], &[2.0]).unwrap();
        bus.read_joints(&mut q).unwrap();
    }
    let t = served.lock().bus().devices()[0].motor_targets_rad().unwrap();
    let max = bus.devices()[0].max_stiffness_rad;
    assert!((t[0] - (0.01 + max)).abs() < 1e-3 && (t[1] - (0.01 - max)).abs() < 1e-3, "{t:?}");
    assert!((bus.applied_references().unwrap()[0] - 0.01).abs() < 1e-3);
}

#[test]
fn a_device_that_goes_silent_mid_trial_is_counted_and_the_others_keep_running() {
    let served = emulated(&[1, 2, 3], EmulatorClock::Lockstep, |_| {});
    let mut bus = open(&served, &[1, 2, 3]);
    bus.prepare(&[0.0; 3], 0).unwrap();
    let mut q = [0.0; 3];
    for _ in 0..50 {
        bus.command(&[0.1; 3], &[0.0; 3]).unwrap();
        bus.read_joints(&mut q).unwrap();
    }
    served.lock().bus_mut().set_unplugged(2, true);
    let frozen = q[1];
    for _ in 0..100 {
        bus.command(&[0.3; 3], &[0.0; 3]).unwrap();
        bus.read_joints(&mut q).unwrap();
    }
    assert_eq!(bus.unanswered_per_joint(), [0, 100, 0]);
    assert_eq!(q[1], frozen, "the silent joint keeps its last reading");
    assert!(q[0] > frozen + 0.1 && q[2] > frozen + 0.1, "the others keep running: {q:?}");
    served.lock().bus_mut().set_unplugged(2, false);
    bus.read_joints(&mut q).unwrap();
    assert!(q[1] > frozen, "answers again");
    // The next trial refuses to start while a device is silent.
    served.lock().bus_mut().set_unplugged(3, true);
    assert!(matches!(bus.prepare(&[0.0; 3], 1), Err(ActuatorError::Fault { joint: Some(2), .. })));
}

/// A port that, once switched on, puts garbage and a corrupted frame in front of every read.
#[derive(Debug)]
struct Noisy(SerialPort, std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Port for Noisy {
    fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.0.write_all(bytes)
    }
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize> {
        const NOISE: [u8; 12] = [0xFF, 0x00, 0x3A, 0x17, 0x3A, 0x3A, 0x01, 0x08, 0x84, 0x00, 0x00, 0x99];
        if !self.1.load(Ordering::SeqCst) {
            return self.0.read_timeout(buf, timeout);
        }
        let n = self.0.read_timeout(&mut buf[NOISE.len()..], timeout)?;
        if n == 0 {
            return Ok(0);
        }
        buf[..NOISE.len()].copy_from_slice(&NOISE);
        Ok(n + NOISE.len())
    }
    fn discard_input(&mut self) -> std::io::Result<()> {
        self.0.discard_input()
    }
}

#[test]
fn garbage_and_bad_checksums_on_the_line_are_counted_and_readings_stay_right() {
    let served = emulated(&[1], EmulatorClock::Lockstep, |_| {});
    let noise = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let port = Noisy(SerialPort::open(served.path(), 2_000_000).unwrap(), noise.clone());
    let mut opts = options(&[1]);
    opts.ids = vec![1];
    let mut bus = QbmoveBus::open(port, opts).unwrap_or_else(|e| panic!("{e}"));
    noise.store(true, Ordering::SeqCst);
    bus.prepare(&[0.2], 0).unwrap();
    let mut q = [0.0];
    bus.read_joints(&mut q).unwrap();
    let c = bus.counts();
    assert!(c.garbage_bytes > 0 && c.bad_checksums > 0, "{c:?}");
    assert_eq!(bus.unanswered_per_joint(), [0]);
    assert!((q[0] - 0.2).abs() <= 0.02, "{q:?}");
}

#[test]
fn the_emergency_stop_switches_every_motor_off_within_one_tick() {
    let served = emulated(&[1, 2], EmulatorClock::Lockstep, |_| {});
    let mut bus = open(&served, &[1, 2]);
    bus.prepare(&[0.0; 2], 0).unwrap();
    bus.command(&[0.1; 2], &[0.0; 2]).unwrap();
    bus.emergency_stop().store(true, Ordering::SeqCst);
    assert!(matches!(bus.command(&[0.1; 2], &[0.0; 2]), Err(ActuatorError::Fault { .. })));
    // The ACTIVATE 0 frames are on the wire; give the emulator's thread a moment.
    std::thread::sleep(Duration::from_millis(50));
    assert!(served.lock().bus().devices().iter().all(|d| !d.powered()));
    assert!(bus.prepare(&[0.0; 2], 1).is_err(), "stopped for good");
}

#[test]
fn dropping_the_bus_switches_the_motors_off() {
    let served = emulated(&[1], EmulatorClock::Lockstep, |_| {});
    let mut bus = open(&served, &[1]);
    bus.prepare(&[0.0], 0).unwrap();
    assert!(served.lock().bus().devices()[0].powered());
    drop(bus);
    std::thread::sleep(Duration::from_millis(50));
    assert!(!served.lock().bus().devices()[0].powered());
}

#[test]
fn after_the_watchdog_expires_the_next_trial_switches_the_motors_on_again() {
    let served = emulated(&[1], EmulatorClock::Realtime, |_| {});
    let port = SerialPort::open(served.path(), 2_000_000).unwrap();
    let mut opts = options(&[1]);
    opts.watchdog_s = 0.1;
    opts.pace = true;
    let mut bus = QbmoveBus::open(port, opts).unwrap();
    bus.prepare(&[0.0], 0).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    {
        let mut e = served.lock();
        e.bus_mut().tick(1e9);
        let d = &e.bus().devices()[0];
        assert_eq!(d.counts().watchdog_expiries, 1);
        assert!(d.powered(), "the firmware keeps the motors on after the watchdog expires");
    }
    bus.prepare(&[0.0], 1).unwrap();
    // Off at start-up, on, on again: each sent twice (broadcast, then addressed).
    assert_eq!(served.lock().bus().devices()[0].counts().activations, 6);
    assert!(served.lock().bus().devices()[0].powered());
}

#[test]
fn devices_set_up_otherwise_are_refused_at_start_up_saying_why() {
    for (configure, says) in [
        (Box::new(|c: &mut DeviceConfig| c.input_mode = 1) as Box<dyn Fn(&mut DeviceConfig)>, "input mode 1"),
        (Box::new(|c: &mut DeviceConfig| c.multipliers[2] = -1.0), "multipliers"),
        (Box::new(|c: &mut DeviceConfig| c.limits_internal[1] = [100, -100]), "motor 2 limits"),
        (Box::new(|c: &mut DeviceConfig| c.resolutions = [1, 2, 1]), "motor resolutions differ"),
    ] {
        let served = emulated(&[1], EmulatorClock::Lockstep, configure);
        let port = SerialPort::open(served.path(), 2_000_000).unwrap();
        match QbmoveBus::open(port, options(&[1])) {
            Err(BusError::Device { id: 1, why }) => assert!(why.contains(says), "{why}"),
            other => panic!("{says}: {other:?}"),
        }
    }
}

/// A device refused at start-up whose firmware powered its motors at boot is switched off
/// before the driver gives up: any exit after the port opened leaves every motor off.
#[test]
fn a_device_refused_at_start_up_is_not_left_powered() {
    let served = emulated(&[1], EmulatorClock::Lockstep, |c| {
        c.input_mode = 1;
        c.startup_activation = true;
    });
    assert!(served.lock().bus().devices()[0].powered(), "powered at boot");
    let port = SerialPort::open(served.path(), 2_000_000).unwrap();
    match QbmoveBus::open(port, options(&[1])) {
        Err(BusError::Device { id: 1, why }) => assert!(why.contains("input mode 1"), "{why}"),
        other => panic!("{other:?}"),
    }
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    while served.lock().bus().devices()[0].powered() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(!served.lock().bus().devices()[0].powered(), "left powered after a refusal at start-up");
}

/// Lockstep (the driver does not pace: the physics must wait for the bus) is allowed only
/// against Pliant's emulator on its lockstep clock, which says so in its info text; a device on
/// the wall clock (the emulator in real time here, as real firmware is) is refused, saying why.
#[test]
fn lockstep_is_refused_against_a_device_on_the_wall_clock() {
    let served = emulated(&[1], EmulatorClock::Realtime, |_| {});
    let port = SerialPort::open(served.path(), 2_000_000).unwrap();
    match QbmoveBus::open(port, options(&[1])) {
        Err(BusError::Device { id: 1, why }) => {
            assert!(why.contains("runs on the wall clock (Pliant's emulator on its realtime clock)"), "{why}")
        }
        other => panic!("{other:?}"),
    }
    // The same device, paced on the wall clock by the driver: fine.
    let port = SerialPort::open(served.path(), 2_000_000).unwrap();
    let mut opts = options(&[1]);
    opts.pace = true;
    let bus = QbmoveBus::open(port, opts).unwrap();
    assert_eq!(bus.devices()[0].info.emulator.as_deref(), Some("realtime"));
}

/// A port that loses the replies of the next `n` reads (they are read off the line and
/// discarded, as if lost on the wire).
#[derive(Debug)]
struct Lossy(SerialPort, std::sync::Arc<std::sync::atomic::AtomicU32>);

impl Port for Lossy {
    fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.0.write_all(bytes)
    }
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize> {
        let n = self.0.read_timeout(buf, timeout)?;
        if n > 0 && self.1.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |k| k.checked_sub(1)).is_ok() {
            return Ok(0);
        }
        Ok(n)
    }
    fn discard_input(&mut self) -> std::io::Result<()> {
        self.0.discard_input()
    }
}

#[test]
fn the_bus_timing_takes_a_reading_lost_now_and_then_and_refuses_a_silent_device() {
    let served = emulated(&[1, 2], EmulatorClock::Lockstep, |_| {});
    let lose = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(0));
    let port = Lossy(SerialPort::open(served.path(), 2_000_000).unwrap(), lose.clone());
    let opts = options(&[1, 2]);
    let retries = opts.retries;
    let mut bus = QbmoveBus::open(port, opts).unwrap_or_else(|e| panic!("{e}"));
    // One reading lost with all its retries: counted, taken.
    lose.store(retries + 1, Ordering::SeqCst);
    let probe = bus.probe(100).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((probe.cycles, probe.devices, probe.unanswered), (100, 2, 1), "{probe:?}");
    // A device silent through the timing: refused, named.
    served.lock().bus_mut().set_unplugged(2, true);
    let err = bus.probe(100).unwrap_err().to_string();
    assert!(err.contains("device 2") && err.contains("did not answer 100 of 100 readings"), "{err}");
    assert!(err.contains("at most 1 may go unanswered"), "{err}");
}
