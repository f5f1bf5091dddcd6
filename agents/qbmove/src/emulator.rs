//! An emulated qbmove bus served on a pseudo-terminal, with a simulated robot behind it: each
//! joint of the robot is one emulated device ([`crate::firmware`]) on one bus, and a driver opens
//! the pseudo-terminal as its serial port.
//!
//! Time ([`EmulatorClock`]):
//! - lockstep: the physics advances one period at the first GET_MEASUREMENTS that follows a
//!   SET_INPUTS (a bus owner's tick is: write every SET_INPUTS, then read every measurement), so
//!   a lockstep plant node over the emulated bus is deterministic;
//! - real time: a thread advances the physics every period on the wall clock, whatever the
//!   driver does, as hardware would.
//!
//! With pacing on, every reply leaves only after the wire time at 2 Mbaud (10 bits a byte, 5 us)
//! of the request and the reply, one transmission at a time (RS-485 is half duplex).
//!
//! Motors: a device with its motors on puts them at its references at once (the firmware's
//! position loop, idealised); with them off they stay where they are.

use crate::firmware::EmulatedBus;
use crate::frame::Decoder;
use crate::port::Pty;
use pliant_sim::Plant;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use crate::frame::BYTE_TIME_2MBAUD;

/// What the emulated devices are attached to.
pub trait Physics: Send + fmt::Debug {
    fn dof(&self) -> usize;
    /// One period with joint `i`'s motors at `targets[i]` (rad; `None`: off, held where they are).
    fn step(&mut self, targets: &[Option<[f64; 2]>]) -> Result<(), String>;
    /// Joint `i`'s motor angles, rad.
    fn motors_rad(&self, i: usize) -> [f64; 2];
    /// Joint `i`'s shaft angle, rad.
    fn shaft_rad(&self, i: usize) -> f64;
}

/// The simulator's robot as [`Physics`]: motor 1 at `r + d`, motor 2 at `r - d`.
#[derive(Debug)]
pub struct PlantPhysics {
    plant: Box<dyn Plant>,
    motors: Vec<[f64; 2]>,
    rest: Vec<f64>,
    r: Vec<f64>,
    d: Vec<f64>,
    /// Times the simulation ran away and was put back at rest.
    pub resets: u64,
}

impl PlantPhysics {
    /// `plant` at rest at `q0_rad`, motors there too.
    pub fn new(mut plant: Box<dyn Plant>, q0_rad: &[f64]) -> Result<Self, String> {
        plant.reset(q0_rad).map_err(|e| e.to_string())?;
        let n = q0_rad.len();
        Ok(Self {
            plant,
            motors: q0_rad.iter().map(|q| [*q, *q]).collect(),
            rest: q0_rad.to_vec(),
            r: vec![0.0; n],
            d: vec![0.0; n],
            resets: 0,
        })
    }
}

impl Physics for PlantPhysics {
    fn dof(&self) -> usize {
        self.motors.len()
    }
    fn step(&mut self, targets: &[Option<[f64; 2]>]) -> Result<(), String> {
        for (i, t) in targets.iter().enumerate() {
            if let Some(t) = t {
                self.motors[i] = *t;
            }
            self.r[i] = 0.5 * (self.motors[i][0] + self.motors[i][1]);
            self.d[i] = 0.5 * (self.motors[i][0] - self.motors[i][1]);
        }
        if let Err(err) = self.plant.step(&self.r, &self.d) {
            self.resets += 1;
            let _ = self.plant.reset(&self.rest);
            for (m, q) in self.motors.iter_mut().zip(&self.rest) {
                *m = [*q, *q];
            }
            return Err(format!("the simulation ran away ({err}): put back at rest at its start pose"));
        }
        Ok(())
    }
    fn motors_rad(&self, i: usize) -> [f64; 2] {
        self.motors[i]
    }
    fn shaft_rad(&self, i: usize) -> f64 {
        self.plant.positions()[i]
    }
}

/// When the emulated physics advances (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmulatorClock {
    Lockstep,
    Realtime,
}

/// The emulated bus and its physics.
#[derive(Debug)]
pub struct Emulator<Ph> {
    bus: EmulatedBus,
    physics: Ph,
    clock: EmulatorClock,
    sniffer: Decoder,
    inputs_since_step: bool,
    steps: u64,
    t0: Instant,
    targets: Vec<Option<[f64; 2]>>,
}

impl<Ph: Physics> Emulator<Ph> {
    /// `bus`'s device `i` is joint `i` of `physics`.
    pub fn new(mut bus: EmulatedBus, physics: Ph, clock: EmulatorClock) -> Self {
        let n = physics.dof();
        // Said on the wire: the driver allows lockstep only against an emulator on lockstep.
        bus.mark_emulated(match clock {
            EmulatorClock::Lockstep => "lockstep",
            EmulatorClock::Realtime => "realtime",
        });
        let mut e = Self {
            bus,
            physics,
            clock,
            sniffer: Decoder::new(),
            inputs_since_step: false,
            steps: 0,
            t0: Instant::now(),
            targets: vec![None; n],
        };
        e.measure();
        e
    }

    pub fn bus(&self) -> &EmulatedBus {
        &self.bus
    }

    pub fn bus_mut(&mut self) -> &mut EmulatedBus {
        &mut self.bus
    }

    pub fn physics(&self) -> &Ph {
        &self.physics
    }

    /// Physics periods run.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    fn now_s(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    fn measure(&mut self) {
        for (i, dev) in self.bus.devices_mut().iter_mut().enumerate() {
            dev.set_positions(self.physics.motors_rad(i), self.physics.shaft_rad(i));
        }
    }

    /// One physics period with the devices' motor targets.
    pub fn step(&mut self) {
        for (t, dev) in self.targets.iter_mut().zip(self.bus.devices()) {
            *t = dev.motor_targets_rad();
        }
        if let Err(err) = self.physics.step(&self.targets) {
            tracing::warn!(%err, "emulated robot");
        }
        self.steps += 1;
        self.inputs_since_step = false;
        self.measure();
        let now = self.now_s();
        self.bus.tick(now);
    }

    /// Bytes from the driver; replies appended to `out`.
    pub fn receive(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        let now = self.now_s();
        if self.clock == EmulatorClock::Realtime {
            self.bus.receive(bytes, now, out);
            return;
        }
        for &b in bytes {
            let mut measure_now = false;
            let mut inputs = false;
            self.sniffer.push(&[b], |f| match f.cmd {
                crate::command::SET_INPUTS => inputs = true,
                crate::command::GET_MEASUREMENTS => measure_now = true,
                _ => {}
            });
            if measure_now && self.inputs_since_step {
                self.step();
            }
            self.bus.receive(&[b], now, out);
            self.inputs_since_step |= inputs;
        }
    }
}

/// An emulator serving on a pseudo-terminal (see [`serve`]); stops when dropped.
#[derive(Debug)]
pub struct Served<Ph: Physics + 'static> {
    pub emulator: Arc<Mutex<Emulator<Ph>>>,
    path: PathBuf,
    link: Option<PathBuf>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl<Ph: Physics + 'static> Served<Ph> {
    /// The path a driver opens: the symlink if one was asked for, else `/dev/pts/N`.
    pub fn path(&self) -> &Path {
        self.link.as_deref().unwrap_or(&self.path)
    }

    pub fn lock(&self) -> MutexGuard<'_, Emulator<Ph>> {
        self.emulator.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Stops serving (the threads end within a few ms) and removes the symlink.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        if let Some(link) = self.link.take() {
            let _ = std::fs::remove_file(link);
        }
    }
}

impl<Ph: Physics + 'static> Drop for Served<Ph> {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Serves `emulator` on a new pseudo-terminal, reachable at `link` (a symlink to it, refused if
/// something else is there) or at its `/dev/pts/N`. Real time: the physics advances every
/// `period_s`. `pacing`: replies wait for the wire time at 2 Mbaud.
pub fn serve<Ph: Physics + 'static>(
    emulator: Emulator<Ph>,
    link: Option<&Path>,
    period_s: f64,
    pacing: bool,
) -> std::io::Result<Served<Ph>> {
    let pty = Pty::open()?;
    let path = pty.slave_path().to_path_buf();
    if let Some(link) = link {
        if let Ok(meta) = std::fs::symlink_metadata(link) {
            if !meta.file_type().is_symlink() {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    format!("{} exists and is not a symlink: not replaced", link.display()),
                ));
            }
            std::fs::remove_file(link)?;
        }
        std::os::unix::fs::symlink(&path, link)?;
    }
    let clock = emulator.clock;
    let emulator = Arc::new(Mutex::new(emulator));
    let stop = Arc::new(AtomicBool::new(false));
    let mut threads = Vec::new();
    {
        let (emulator, stop) = (emulator.clone(), stop.clone());
        threads.push(
            std::thread::Builder::new()
                .name("qbmove emulator".into())
                .spawn(move || serve_bytes(&pty, &emulator, &stop, pacing))?,
        );
    }
    if clock == EmulatorClock::Realtime {
        let (emulator, stop) = (emulator.clone(), stop.clone());
        let dt = Duration::from_secs_f64(period_s);
        threads.push(std::thread::Builder::new().name("qbmove physics".into()).spawn(move || {
            let t0 = Instant::now();
            let mut k: u32 = 0;
            while !stop.load(Ordering::SeqCst) {
                k += 1;
                let due = t0 + dt * k;
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
                emulator.lock().unwrap_or_else(PoisonError::into_inner).step();
            }
        })?);
    }
    Ok(Served { emulator, path, link: link.map(Path::to_path_buf), stop, threads })
}

fn serve_bytes<Ph: Physics>(pty: &Pty, emulator: &Mutex<Emulator<Ph>>, stop: &AtomicBool, pacing: bool) {
    let mut buf = [0u8; 4096];
    let mut out = Vec::with_capacity(4096);
    let mut wire_free = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        let n = match pty.read_timeout(&mut buf, Duration::from_millis(20)) {
            Ok(n) => n,
            Err(err) => {
                tracing::error!(%err, "emulated bus: reading the pseudo-terminal");
                return;
            }
        };
        if n == 0 {
            continue;
        }
        let arrived = Instant::now();
        out.clear();
        emulator.lock().unwrap_or_else(PoisonError::into_inner).receive(&buf[..n], &mut out);
        if pacing {
            let start = wire_free.max(arrived);
            wire_free = start + BYTE_TIME_2MBAUD * (n + out.len()) as u32;
            if !out.is_empty() {
                while Instant::now() < wire_free {
                    std::hint::spin_loop();
                }
            }
        }
        if !out.is_empty() {
            if let Err(err) = pty.write_all(&out) {
                tracing::error!(%err, "emulated bus: writing the pseudo-terminal");
                return;
            }
        }
    }
}
