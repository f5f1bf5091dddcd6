//! The bus owner: one process owns a serial port and drives every qbmove on it as one
//! [`Actuator`] (qbmoves are daisy-chained, so the joints of a robot share a port).
//!
//! Start-up ([`QbmoveBus::open`]): every id is pinged, then its GET_INFO text (the max stiffness:
//! never a fallback) and its parameter list (resolutions, position limits, control mode) are read
//! and checked; the watchdog is set. The motors stay off.
//!
//! A trial ([`Actuator::prepare`]): the motors are switched on only when every measured shaft is
//! within `activate_within_rad` of the trial's start (ACTIVATE resets the references to the
//! measured motor positions, so nothing jumps), then the references ramp to the start pose at
//! `approach_speed_rad_per_s`; once every shaft is at rest (its readings within
//! `settle_tolerance_rad` for 0.2 s), the motors' mean is shifted by the error left and the
//! wait starts again, until every shaft rests within `settle_tolerance_rad` of its start: a load
//! deflects a soft joint by an amount only a model would know.
//!
//! Per tick: [`Actuator::read_joints`] sends GET_MEASUREMENTS to each device in turn and waits for
//! its reply (half duplex: one device talks at a time), stale input dropped first, with a per-read
//! timeout and a bounded number of retries (none for a device already silent); a reply must have
//! its command's length. [`Actuator::command`] writes every device's SET_INPUTS (no reply) in
//! bursts of at most 24 bytes with a pause between them: every device receives every byte into a
//! 32-byte buffer, which the firmware clears whole when it overflows (`main.c`). A device that
//! does not answer keeps its last reading, is counted per joint and logged, and the others keep
//! running.
//!
//! The line: 130 bytes of 0xFF at start-up and after each long reply bring every device's
//! receiver back to waiting for a frame (`interrupt_manager` has no timeout, and the other
//! devices scan a long reply for a header).
//!
//! A command `(r, d)` becomes motor references `m1 = r + d`, `m2 = r - d` (rad) in wire ticks at
//! the motors' resolution; `|d|` is capped at the device's max stiffness, every motor's step per
//! tick at `max_motor_speed_rad_per_s * period`, and each reference to the device's position limits
//! (in wire terms `[-sup, -inf]`, as `cmd_set_inputs` clamps after negating). Altered commands
//! are counted.
//!
//! Stopping: an emergency stop ([`QbmoveBus::emergency_stop`], shared with a zenoh subscriber or
//! a Ctrl-C handler; or [`Actuator::halt`]) makes the next call switch every motor off (ACTIVATE 0,
//! broadcast and addressed, confirmed device by device with GET_ACTIVATE and sent again until it
//! says off) and fail; [`QbmoveBus::shutdown`] and dropping the bus do the same. On this firmware the
//! watchdog does **not** switch the motors off when it expires (it clears a flag only), so it is
//! set for what it is worth and never relied on.

use crate::command::{
    self, parse_info, parse_measurements, parse_params, request_into, set_inputs_into, DeviceInfo, DeviceParams,
    ACTIVATE, BROADCAST_ID, GET_ACTIVATE, GET_INFO, GET_MEASUREMENTS, GET_PARAM_LIST, MOTORS_ON, PING, SET_WATCHDOG,
};
use crate::frame::{Decoder, Frame};
use crate::port::Port;
use crate::units::Resolution;
use pliant_model::actuator::{Actuator, ActuatorError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The largest write to the bus at once, bytes (the devices' receive buffer holds 32).
const MAX_BURST: usize = 24;
/// The pause between bursts, beyond their wire time.
const BURST_PAUSE: Duration = Duration::from_micros(100);
/// GET_ACTIVATE asked this many times (2 ms apart) before a device is said to refuse.
const ACTIVATE_CHECKS: usize = 5;
/// A shaft is at rest when its readings over this long stay within the settle tolerance, s.
const REST_WINDOW_S: f64 = 0.2;
/// The largest correction of the motors' mean while settling, rad.
const SETTLE_MAX_OFFSET_RAD: f64 = 1.5;

/// How the bus owner behaves (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct BusOptions {
    /// Device ids, one per joint, in joint order (1..=255; 0 is the broadcast id).
    pub ids: Vec<u8>,
    /// The control period, s.
    pub period_s: f64,
    /// How long to wait for a reply.
    pub read_timeout: Duration,
    /// Retries after a read that timed out or failed.
    pub retries: u32,
    /// The watchdog timeout set at start-up, s (0 disables it).
    pub watchdog_s: f64,
    /// Whether [`Actuator::prepare`] waits one period per step on the wall clock (hardware, real
    /// time); off for an emulated bus in lockstep, whose time advances with the commands.
    pub pace: bool,
    /// Largest change of a motor reference per second, rad/s.
    pub max_motor_speed_rad_per_s: f64,
    /// Speed of the ramp to a trial's start pose, rad/s.
    pub approach_speed_rad_per_s: f64,
    /// The motors are switched on only with every shaft this close to the start, rad.
    pub activate_within_rad: f64,
    /// The ramp is over when every shaft is this close to the start, rad.
    pub settle_tolerance_rad: f64,
    /// The ramp must be over within this time, s.
    pub settle_timeout_s: f64,
}

impl BusOptions {
    pub fn new(ids: Vec<u8>, period_s: f64) -> Self {
        Self {
            ids,
            period_s,
            read_timeout: Duration::from_millis(3),
            retries: 2,
            watchdog_s: 0.5,
            pace: true,
            max_motor_speed_rad_per_s: 100.0,
            approach_speed_rad_per_s: 0.5,
            activate_within_rad: 0.5,
            settle_tolerance_rad: 0.0016,
            settle_timeout_s: 30.0,
        }
    }

    /// Checks the options, naming the offending one.
    pub fn validate(&self) -> Result<(), BusError> {
        let bad = |what: &'static str, why: String| Err(BusError::Options { what, why });
        if self.ids.is_empty() {
            return bad("ids", "no device ids".into());
        }
        for (i, id) in self.ids.iter().enumerate() {
            if *id == BROADCAST_ID {
                return bad("ids", "id 0 is the broadcast id: every device answers it".into());
            }
            if self.ids[..i].contains(id) {
                return bad("ids", format!("id {id} is listed twice"));
            }
        }
        if !(self.period_s > 1e-5 && self.period_s <= 1.0) {
            return bad("period_s", format!("{} s is outside 10 us ..= 1 s", self.period_s));
        }
        for (what, v) in [
            ("max_motor_speed_rad_per_s", self.max_motor_speed_rad_per_s),
            ("approach_speed_rad_per_s", self.approach_speed_rad_per_s),
            ("activate_within_rad", self.activate_within_rad),
            ("settle_tolerance_rad", self.settle_tolerance_rad),
            ("settle_timeout_s", self.settle_timeout_s),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(what, format!("{v} is not a positive number"));
            }
        }
        if !(self.watchdog_s >= 0.0 && self.watchdog_s <= 5.0) {
            return bad("watchdog_s", format!("{} s is outside 0 ..= 5 s (the firmware's range)", self.watchdog_s));
        }
        if self.read_timeout.is_zero() || self.read_timeout > Duration::from_secs(1) {
            return bad("read_timeout", format!("{:?} is outside (0, 1 s]", self.read_timeout));
        }
        if self.retries > 10 {
            return bad("retries", format!("{} is more than 10", self.retries));
        }
        Ok(())
    }
}

/// Why the bus could not start or go on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    #[error("bus option `{what}`: {why}")]
    Options { what: &'static str, why: String },
    #[error("serial link: {0}")]
    Io(#[from] std::io::Error),
    #[error("device {id}: no answer to {what}")]
    Silent { id: u8, what: &'static str },
    #[error("device {id}: {why}")]
    Device { id: u8, why: String },
}

/// What the bus owner knows of one device.
#[derive(Debug, Clone)]
pub struct JointDevice {
    pub id: u8,
    pub info: DeviceInfo,
    pub params: DeviceParams,
    /// Motor resolution (both motors share it, checked at start-up).
    motor_res: Resolution,
    shaft_res: Resolution,
    /// The largest `|d|`, rad.
    pub max_stiffness_rad: f64,
    /// `[lo, hi]` of each motor reference in wire ticks.
    pub limits_wire: [[i32; 2]; 2],
    /// The last measurement, wire ticks.
    last: [i16; 3],
    /// The last references sent, wire ticks.
    sent: [i16; 2],
    /// Reads that got no valid reply (after retries), since start-up.
    pub unanswered: u64,
    /// Consecutive unanswered reads.
    silent_for: u64,
}

impl JointDevice {
    /// The last measured shaft angle, rad.
    pub fn shaft_rad(&self) -> f64 {
        self.shaft_res.to_rad(self.last[2] as i32)
    }
    fn motors_rad(&self) -> [f64; 2] {
        [self.motor_res.to_rad(self.last[0] as i32), self.motor_res.to_rad(self.last[1] as i32)]
    }
}

/// What [`QbmoveBus::probe`] measured: the time of one tick's bus I/O, s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusProbe {
    pub cycles: usize,
    pub devices: usize,
    pub p50_s: f64,
    pub p99_s: f64,
    pub max_s: f64,
    /// Readings of the probe no device answered (after retries), every device's together; each
    /// device within [`PROBE_MAX_UNANSWERED`] of the cycles.
    pub unanswered: u64,
}

impl BusProbe {
    /// The shortest control period this bus holds: its p99 tick over the share of a period the
    /// bus may take ([`BUS_SHARE_OF_PERIOD`]), rounded up to 0.1 ms.
    pub fn shortest_period_s(&self) -> f64 {
        (self.p99_s / BUS_SHARE_OF_PERIOD * 1e4).ceil() / 1e4
    }

    /// Whether a control period of `period_s` leaves the bus its share on a typical tick (p50:
    /// the machine's scheduling spikes are the trials' deadline misses, which admission bounds).
    pub fn holds(&self, period_s: f64) -> bool {
        self.p50_s <= BUS_SHARE_OF_PERIOD * period_s
    }
}

/// The share of a control period the bus's I/O may take: the rest is the agents' round trip
/// for the commands and the plant's step.
pub const BUS_SHARE_OF_PERIOD: f64 = 0.7;

/// Ticks [`QbmoveBus::probe`] times at start-up of a real-time node.
pub const PROBE_CYCLES: usize = 300;

/// The share of the probe's readings a device may leave unanswered (after retries) and still be
/// taken: 1 % (3 of [`PROBE_CYCLES`]). A tick's reading lost now and then is what the trials
/// tolerate too (the last reading is kept and counted); a device silent more often than that is
/// refused at start-up. On a loaded machine an emulated device once missed 1 of 300.
pub const PROBE_MAX_UNANSWERED: f64 = 0.01;

/// Counters of the bus since start-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusCounts {
    pub reads: u64,
    pub retries: u64,
    pub unanswered: u64,
    pub writes: u64,
    /// Bytes and frames the reply decoder threw away.
    pub garbage_bytes: u64,
    pub bad_checksums: u64,
    /// Valid frames from an id or with a command not asked for.
    pub stray_frames: u64,
}

/// The bus owner (see the module docs).
#[derive(Debug)]
pub struct QbmoveBus<P: Port> {
    port: P,
    opts: BusOptions,
    joints: Vec<JointDevice>,
    decoder: Decoder,
    tx: Vec<u8>,
    on: bool,
    estop: Arc<AtomicBool>,
    stopped: bool,
    applied_r: Vec<f64>,
    altered: u64,
    /// Per joint, unanswered reads since the last prepare.
    stale: Vec<u64>,
    counts: BusCounts,
}

/// A device [`scan`] found: its id, and its info or why it could not be read.
pub type Found = (u8, Result<DeviceInfo, String>);

/// How long start-up waits for each device's answer to a PING (or four read timeouts, if
/// longer), per attempt: start-up is not on a tick, and a device that answers late there is
/// slow, not absent (an emulated bus on a loaded 2-core machine let one device's answer miss
/// the 12 ms of four 3 ms read timeouts, three times in a row, and the fleet stopped as if the
/// device were not on the bus). An absent device costs (retries + 1) times this.
pub const STARTUP_PING_TIMEOUT: Duration = Duration::from_millis(100);

/// Lists the devices answering a PING on `port` among `ids`, with their info where it reads.
pub fn scan<P: Port>(
    port: &mut P,
    ids: impl IntoIterator<Item = u8>,
    timeout: Duration,
) -> Result<Vec<Found>, BusError> {
    let mut found = Vec::new();
    let mut decoder = Decoder::new();
    for id in ids.into_iter().filter(|id| *id != BROADCAST_ID) {
        if transact(port, &mut decoder, id, PING, &[], timeout, 0, &mut BusCounts::default()).is_ok() {
            let info = read_info(port, id).map_err(|e| e.to_string());
            found.push((id, info));
        }
    }
    Ok(found)
}

/// Sends `cmd` to `id` and waits for its reply frame (same id and command), retrying.
#[allow(clippy::too_many_arguments)]
fn transact<P: Port>(
    port: &mut P,
    decoder: &mut Decoder,
    id: u8,
    cmd: u8,
    data: &[u8],
    timeout: Duration,
    retries: u32,
    counts: &mut BusCounts,
) -> Result<Frame, BusError> {
    let mut req = Vec::with_capacity(10);
    request_into(id, cmd, data, &mut req);
    let mut buf = [0u8; 256];
    for attempt in 0..=retries {
        if attempt > 0 {
            counts.retries += 1;
        }
        // A reply that came after an earlier timeout must not answer this request.
        decoder.reset();
        port.discard_input()?;
        port.write_all(&req)?;
        let deadline = Instant::now() + timeout;
        let mut got: Option<Frame> = None;
        while got.is_none() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            let n = port.read_timeout(&mut buf, deadline - now)?;
            if n == 0 {
                continue;
            }
            let before = decoder.counts();
            decoder.push(&buf[..n], |f| {
                if got.is_none()
                    && f.id == id
                    && f.cmd == cmd
                    && !matches!(reply_len(cmd), Some(n) if f.data.len() != n)
                {
                    got = Some(f);
                } else {
                    counts.stray_frames += 1;
                }
            });
            let after = decoder.counts();
            counts.garbage_bytes += after.garbage_bytes - before.garbage_bytes;
            counts.bad_checksums += after.bad_checksums - before.bad_checksums;
        }
        if let Some(f) = got {
            return Ok(f);
        }
    }
    Err(BusError::Silent { id, what: command_name(cmd) })
}

/// The data length of `cmd`'s reply frame, where it is fixed (a request echoed by an adapter,
/// with no data, is not taken for the reply).
fn reply_len(cmd: u8) -> Option<usize> {
    match cmd {
        PING => Some(0),
        GET_ACTIVATE => Some(1),
        GET_MEASUREMENTS => Some(6),
        _ => None,
    }
}

/// Bytes that bring every device's receiver back to waiting for a frame, whatever state a
/// truncated frame or a long reply left it in (`interrupt_manager` has no timeout: a device inside
/// a frame eats up to 128 bytes). 0xFF: a LEN of 255 is dropped, an id of 255 is skipped, a frame
/// completed with them has command 0xFF, which nothing handles (0x00 would be a valid PING).
const FLUSH: [u8; 130] = [0xFF; 130];

fn command_name(cmd: u8) -> &'static str {
    match cmd {
        PING => "PING",
        GET_INFO => "GET_INFO",
        GET_PARAM_LIST => "GET_PARAM_LIST",
        GET_ACTIVATE => "GET_ACTIVATE",
        GET_MEASUREMENTS => "GET_MEASUREMENTS",
        _ => "a command",
    }
}

/// Reads raw bytes until `gap` passes with none, at most `max` bytes or `total` time.
fn read_until_silence<P: Port>(port: &mut P, max: usize, first: Duration, gap: Duration) -> Result<Vec<u8>, BusError> {
    let mut out = Vec::new();
    let mut buf = [0u8; 512];
    let mut wait = first;
    let end = Instant::now() + Duration::from_secs(2);
    while out.len() < max && Instant::now() < end {
        let n = port.read_timeout(&mut buf, wait)?;
        if n == 0 {
            break;
        }
        out.extend_from_slice(&buf[..n.min(max - out.len())]);
        wait = gap;
    }
    Ok(out)
}

/// Sends `cmd` with the `u16` index 0 to `id` and reads its long reply (at most `max` bytes)
/// until 20 ms pass without a byte; an error if nothing came within 200 ms.
fn long_reply<P: Port>(port: &mut P, id: u8, cmd: u8, max: usize) -> Result<Vec<u8>, BusError> {
    port.discard_input()?;
    let mut req = Vec::new();
    request_into(id, cmd, &[0, 0], &mut req);
    port.write_all(&req)?;
    let raw = read_until_silence(port, max, Duration::from_millis(200), Duration::from_millis(20))?;
    if raw.is_empty() {
        return Err(BusError::Silent { id, what: command_name(cmd) });
    }
    Ok(raw)
}

/// GET_INFO: raw text, ended by silence (about 1 kB, 5 ms at 2 Mbaud).
fn read_info<P: Port>(port: &mut P, id: u8) -> Result<DeviceInfo, BusError> {
    let raw = long_reply(port, id, GET_INFO, 2048)?;
    let text = String::from_utf8_lossy(&raw);
    let info = parse_info(&text).map_err(|e| BusError::Device { id, why: e.to_string() })?;
    if info.id != id {
        return Err(BusError::Device { id, why: format!("its info says ID {}", info.id) });
    }
    Ok(info)
}

/// GET_PARAM_LIST index 0: `:: ID LEN` then 1151 or 1201 bytes (the `LEN` byte is their count
/// mod 256, so it is not trusted; the parameter count in the payload says the length).
fn read_params<P: Port>(port: &mut P, id: u8) -> Result<DeviceParams, BusError> {
    let raw = long_reply(port, id, GET_PARAM_LIST, 4 + 1201)?;
    let start = raw
        .windows(5)
        .position(|w| w[..3] == [0x3A, 0x3A, id] && w[4] == GET_PARAM_LIST)
        .ok_or_else(|| BusError::Device { id, why: "its parameter list has no header".into() })?;
    let mut payload = &raw[(start + 4).min(raw.len())..];
    // The length follows from the parameter count; bytes after it are not the device's reply.
    if let Some(len) = payload.get(1).and_then(|c| command::param_list_len(*c)) {
        payload = &payload[..len.min(payload.len())];
    }
    parse_params(payload).map_err(|e| BusError::Device { id, why: e.to_string() })
}

impl<P: Port> QbmoveBus<P> {
    /// Starts the bus (see the module docs): every device must answer and be usable.
    pub fn open(mut port: P, opts: BusOptions) -> Result<Self, BusError> {
        opts.validate()?;
        let mut decoder = Decoder::new();
        let mut counts = BusCounts::default();
        let joints = match Self::find_devices(&mut port, &opts, &mut decoder, &mut counts) {
            Ok(joints) => joints,
            Err(err) => {
                // A device refused (or one did not answer) after the port opened: a device whose
                // firmware activates its motors at power-on must not be left powered. Switched off
                // unconfirmed (broadcast, then each id): the bus is not usable to confirm it.
                // FLUSH first: a device left mid-frame by the failed exchange would swallow it.
                let mut off = FLUSH.to_vec();
                request_into(BROADCAST_ID, ACTIVATE, &[0], &mut off);
                for &id in &opts.ids {
                    request_into(id, ACTIVATE, &[0], &mut off);
                }
                if let Err(e) = port.write_all(&off) {
                    tracing::error!(%e, "could not send ACTIVATE 0 after a failed start-up");
                } else {
                    tracing::info!(ids = ?opts.ids, "start-up failed: ACTIVATE 0 sent to every device");
                }
                return Err(err);
            }
        };
        let mut bus = Self {
            port,
            applied_r: vec![0.0; joints.len()],
            stale: vec![0; joints.len()],
            joints,
            opts,
            decoder,
            tx: Vec::with_capacity(64),
            on: false,
            estop: Arc::new(AtomicBool::new(false)),
            stopped: false,
            altered: 0,
            counts,
        };
        // From here the bus exists: any failure drops it, and dropping switches every motor off.
        bus.set_motors(false)?;
        let v = command::watchdog_setting(bus.opts.watchdog_s);
        bus.tx.clear();
        request_into(BROADCAST_ID, SET_WATCHDOG, &[v], &mut bus.tx);
        bus.port.write_all(&bus.tx)?;
        bus.measure_all()?;
        Ok(bus)
    }

    /// Start-up's checks (see the module docs): every device answers, and is usable.
    fn find_devices(
        port: &mut P,
        opts: &BusOptions,
        decoder: &mut Decoder,
        counts: &mut BusCounts,
    ) -> Result<Vec<JointDevice>, BusError> {
        port.write_all(&FLUSH)?;
        std::thread::sleep(Duration::from_millis(2));
        port.discard_input()?;
        let mut joints = Vec::with_capacity(opts.ids.len());
        for &id in &opts.ids {
            let timeout = (opts.read_timeout * 4).max(STARTUP_PING_TIMEOUT);
            transact(port, decoder, id, PING, &[], timeout, opts.retries, counts)?;
            let info = read_info(port, id)?;
            // The other devices scanned that text for a header: bring them back to waiting.
            port.write_all(&FLUSH)?;
            // Lockstep (the driver does not pace the ticks) waits for the bus before the physics
            // moves: only Pliant's emulator on its lockstep clock does; a device on the wall
            // clock, as real firmware is, would run on while the fleet waits.
            if !opts.pace && info.emulator.as_deref() != Some("lockstep") {
                return Err(BusError::Device {
                    id,
                    why: format!(
                        "runs on the wall clock ({}): lockstep needs Pliant's emulator on its lockstep clock \
                         (`pliant plant CONFIG --serve-qbmove PATH`); use --clock realtime",
                        match &info.emulator {
                            Some(clock) => format!("Pliant's emulator on its {clock} clock"),
                            None => "its info names no emulator: real firmware".into(),
                        }
                    ),
                });
            }
            let params = read_params(port, id)?;
            port.write_all(&FLUSH)?;
            if params.input_mode != 0 {
                return Err(BusError::Device {
                    id,
                    why: format!("input mode {} (0, references from the bus, is needed)", params.input_mode),
                });
            }
            if params.multipliers.iter().any(|m| *m != 1.0) {
                return Err(BusError::Device {
                    id,
                    why: format!(
                        "measurement multipliers {:?} (1.0 is needed: positions would be scaled)",
                        params.multipliers
                    ),
                });
            }
            for (k, [inf, sup]) in params.limits_internal.iter().enumerate() {
                if params.limits_active && inf > sup {
                    return Err(BusError::Device { id, why: format!("motor {} limits inf {inf} > sup {sup}", k + 1) });
                }
            }
            if params.id != id {
                return Err(BusError::Device { id, why: format!("its parameter list says ID {}", params.id) });
            }
            if params.control_mode != 0 {
                return Err(BusError::Device {
                    id,
                    why: format!("control mode {} (position control, 0, is needed)", params.control_mode),
                });
            }
            let [r1, r2, rs] = params.resolutions;
            if r1 != r2 {
                return Err(BusError::Device {
                    id,
                    why: format!("motor resolutions differ ({} and {})", r1.get(), r2.get()),
                });
            }
            let limits_wire = if params.limits_active {
                let wire = |v: i32| v.clamp(i16::MIN as i32 + 1, i16::MAX as i32);
                params.limits_internal.map(|[inf, sup]| [wire(-sup), wire(-inf)])
            } else {
                [[i16::MIN as i32, i16::MAX as i32]; 2]
            };
            let max_stiffness_rad = r1.to_rad(info.max_stiffness_ticks);
            tracing::info!(
                id,
                firmware = %info.firmware,
                resolution = r1.get(),
                max_stiffness_rad,
                limits = ?limits_wire,
                "qbmove found"
            );
            joints.push(JointDevice {
                id,
                info,
                params,
                motor_res: r1,
                shaft_res: rs,
                max_stiffness_rad,
                limits_wire,
                last: [0; 3],
                sent: [0; 2],
                unanswered: 0,
                silent_for: 0,
            });
        }
        Ok(joints)
    }

    /// What start-up found, per joint.
    pub fn devices(&self) -> &[JointDevice] {
        &self.joints
    }

    pub fn counts(&self) -> BusCounts {
        self.counts
    }

    /// Unanswered reads per joint since start-up.
    pub fn unanswered_per_joint(&self) -> Vec<u64> {
        self.joints.iter().map(|j| j.unanswered).collect()
    }

    /// Whether the motors are on.
    pub fn motors_on(&self) -> bool {
        self.on
    }

    /// The emergency stop: set it from anywhere (a zenoh subscriber, a signal handler); the next
    /// call on the bus switches every motor off and fails.
    pub fn emergency_stop(&self) -> Arc<AtomicBool> {
        self.estop.clone()
    }

    /// Switches every motor off and stops the bus; later calls fail.
    pub fn shutdown(&mut self) -> Result<(), BusError> {
        if self.stopped {
            return Ok(());
        }
        self.stopped = true;
        self.motors_off_confirmed()
    }

    fn set_motors(&mut self, on: bool) -> Result<(), BusError> {
        self.tx.clear();
        // Broadcast: ACTIVATE has no reply, so nothing collides; then each id too, in case a
        // device misses the broadcast.
        request_into(BROADCAST_ID, ACTIVATE, &[if on { MOTORS_ON } else { 0 }], &mut self.tx);
        for j in &self.joints {
            request_into(j.id, ACTIVATE, &[if on { MOTORS_ON } else { 0 }], &mut self.tx);
        }
        self.write_bursts()?;
        self.on = on;
        Ok(())
    }

    /// Switches every motor off and checks, device by device, that GET_ACTIVATE says so,
    /// sending ACTIVATE 0 again up to [`ACTIVATE_CHECKS`] times (a device that missed it would keep
    /// holding its last reference: the watchdog does not switch motors off). The devices that
    /// still do not confirm are named in the error.
    fn motors_off_confirmed(&mut self) -> Result<(), BusError> {
        self.port.write_all(&FLUSH)?;
        self.set_motors(false)?;
        let mut unconfirmed = Vec::new();
        for i in 0..self.joints.len() {
            let id = self.joints[i].id;
            if !self.confirm_motors(id, false)? {
                unconfirmed.push(id);
            }
        }
        if unconfirmed.is_empty() {
            Ok(())
        } else {
            Err(BusError::Device {
                id: unconfirmed[0],
                why: format!("devices {unconfirmed:?} did not confirm their motors off"),
            })
        }
    }

    /// Asks device `id` with GET_ACTIVATE until it reports its motors `on` (a non-zero flag) or
    /// off (zero), 2 ms after the last ACTIVATE (the flag is the last 1 ms control cycle's) and
    /// at most [`ACTIVATE_CHECKS`] times, sending ACTIVATE again after any other answer or none
    /// (after a watchdog expiry the firmware clears the flag again until a byte is handled in its
    /// idle loop, which may undo an ACTIVATE; ACTIVATE resets the references to the measured
    /// motors, so sending it again moves nothing). Whether the device confirmed.
    fn confirm_motors(&mut self, id: u8, on: bool) -> Result<bool, BusError> {
        for _ in 0..ACTIVATE_CHECKS {
            std::thread::sleep(Duration::from_millis(2));
            let reply = transact(
                &mut self.port,
                &mut self.decoder,
                id,
                GET_ACTIVATE,
                &[],
                self.opts.read_timeout,
                self.opts.retries,
                &mut self.counts,
            );
            match reply {
                Ok(f) if (f.data.first().copied().unwrap_or(0) != 0) == on => return Ok(true),
                Ok(_) | Err(BusError::Silent { .. }) => {}
                Err(e) => return Err(e),
            }
            self.tx.clear();
            request_into(id, ACTIVATE, &[if on { MOTORS_ON } else { 0 }], &mut self.tx);
            self.port.write_all(&self.tx)?;
        }
        Ok(false)
    }

    /// Writes `self.tx` in bursts of at most [`MAX_BURST`] bytes, each after the previous one's
    /// wire time and a pause: every device receives every byte into a 32-byte buffer, cleared
    /// whole when it overflows (`main.c`).
    fn write_bursts(&mut self) -> Result<(), BusError> {
        let mut rest = &self.tx[..];
        while !rest.is_empty() {
            // Frames are cut at frame boundaries: find the last header within the burst.
            let mut cut = rest.len().min(MAX_BURST);
            if cut < rest.len() {
                cut = (1..=cut).rev().find(|&k| rest[k..].starts_with(&crate::frame::HEADER)).unwrap_or(cut);
            }
            self.port.write_all(&rest[..cut])?;
            rest = &rest[cut..];
            if !rest.is_empty() {
                let wait = crate::frame::BYTE_TIME_2MBAUD * cut as u32 + BURST_PAUSE;
                let until = Instant::now() + wait;
                while Instant::now() < until {
                    std::hint::spin_loop();
                }
            }
        }
        Ok(())
    }

    /// A stop request (an emergency stop, or a planned stop of the node that owns the bus: the
    /// node says which) or a shutdown: motors off, an error.
    fn check_running(&mut self) -> Result<(), ActuatorError> {
        if self.estop.load(Ordering::SeqCst) && !self.stopped {
            match self.shutdown() {
                Ok(()) => tracing::info!("stop requested: every motor switched off"),
                Err(err) => tracing::error!(%err, "stop requested: could not confirm every motor off"),
            }
        }
        if self.stopped {
            return Err(ActuatorError::Fault {
                joint: None,
                message: "the bus is stopped (emergency stop or shutdown)".into(),
            });
        }
        Ok(())
    }

    /// GET_MEASUREMENTS from every device; a silent one keeps its last reading.
    fn measure_all(&mut self) -> Result<(), BusError> {
        for i in 0..self.joints.len() {
            self.counts.reads += 1;
            let id = self.joints[i].id;
            // A device already silent is asked once a tick, without retries: its timeouts
            // would take the others' time.
            let retries = if self.joints[i].silent_for > 0 { 0 } else { self.opts.retries };
            let r = transact(
                &mut self.port,
                &mut self.decoder,
                id,
                GET_MEASUREMENTS,
                &[],
                self.opts.read_timeout,
                retries,
                &mut self.counts,
            );
            let j = &mut self.joints[i];
            match r.as_ref().ok().and_then(parse_measurements) {
                Some(m) => {
                    if j.silent_for > 0 {
                        tracing::info!(id, joint = i, after = j.silent_for, "device answers again");
                    }
                    j.last = m;
                    j.silent_for = 0;
                }
                None => {
                    if let Err(BusError::Io(e)) = r {
                        return Err(BusError::Io(e));
                    }
                    j.unanswered += 1;
                    j.silent_for += 1;
                    self.stale[i] += 1;
                    self.counts.unanswered += 1;
                    if j.silent_for == 1 || j.unanswered.is_multiple_of(1000) {
                        tracing::warn!(
                            id,
                            joint = i,
                            unanswered = j.unanswered,
                            "device did not answer: its last reading is kept"
                        );
                    }
                }
            }
        }
        Ok(())
    }

    /// Times `cycles` ticks' worth of the bus's I/O before any trial, with the motors off:
    /// GET_MEASUREMENTS from every device, then SET_INPUTS holding every motor where it was
    /// measured (nothing moves: the motors are off, and ACTIVATE resets the references to the
    /// measured motors anyway). What a control period must leave room for. A device that left
    /// more than [`PROBE_MAX_UNANSWERED`] of its readings unanswered is an error; fewer are
    /// counted in the probe and logged. The stale-reading counts are reset afterwards.
    pub fn probe(&mut self, cycles: usize) -> Result<BusProbe, BusError> {
        let mut took = Vec::with_capacity(cycles);
        for _ in 0..cycles.max(1) {
            let start = Instant::now();
            self.measure_all()?;
            let hold: Vec<[i16; 2]> = self
                .joints
                .iter()
                .map(|j| {
                    let m = j.motors_rad();
                    [0, 1].map(|k| {
                        let t = j.motor_res.to_ticks(m[k]) as i32;
                        t.clamp(j.limits_wire[k][0], j.limits_wire[k][1]) as i16
                    })
                })
                .collect();
            self.send_inputs(&hold)?;
            took.push(start.elapsed().as_secs_f64());
        }
        let allowed = (PROBE_MAX_UNANSWERED * took.len() as f64).floor() as u64;
        if let Some(i) = self.stale.iter().position(|n| *n > allowed) {
            let (id, n) = (self.joints[i].id, self.stale[i]);
            return Err(BusError::Device {
                id,
                why: format!(
                    "did not answer {n} of {} readings while the bus was timed (at most {allowed} may go unanswered)",
                    took.len()
                ),
            });
        }
        let unanswered: u64 = self.stale.iter().sum();
        for (j, n) in self.joints.iter().zip(&self.stale).filter(|(_, n)| **n > 0) {
            tracing::warn!(
                id = j.id,
                unanswered = n,
                of = took.len(),
                "a device left readings of the bus's timing unanswered"
            );
        }
        self.stale.fill(0);
        took.sort_by(f64::total_cmp);
        let at = |p: f64| took[((took.len() - 1) as f64 * p).round() as usize];
        Ok(BusProbe {
            cycles: took.len(),
            devices: self.joints.len(),
            p50_s: at(0.5),
            p99_s: at(0.99),
            max_s: at(1.0),
            unanswered,
        })
    }

    /// Writes every joint's references `m` (wire ticks) in one write.
    fn send_inputs(&mut self, m: &[[i16; 2]]) -> Result<(), BusError> {
        self.tx.clear();
        for (j, m) in self.joints.iter_mut().zip(m) {
            set_inputs_into(j.id, m[0], m[1], &mut self.tx);
            j.sent = *m;
        }
        self.counts.writes += 1;
        self.write_bursts()
    }

    /// Waits one period on the wall clock when pacing.
    fn pace(&self, since: Instant) {
        if self.opts.pace {
            let due = since + Duration::from_secs_f64(self.opts.period_s);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }

    fn link(e: BusError) -> ActuatorError {
        ActuatorError::Link(e.to_string())
    }

    fn wrong(what: &'static str, expected: usize, got: usize) -> ActuatorError {
        ActuatorError::WrongLength { what, expected, got }
    }
}

impl<P: Port> Actuator for QbmoveBus<P> {
    fn dof(&self) -> usize {
        self.joints.len()
    }

    fn prepare(&mut self, q0_rad: &[f64], _episode: u64) -> Result<(), ActuatorError> {
        self.check_running()?;
        let n = self.joints.len();
        if q0_rad.len() != n {
            return Err(Self::wrong("start pose", n, q0_rad.len()));
        }
        self.measure_all().map_err(Self::link)?;
        for (i, (j, q0)) in self.joints.iter().zip(q0_rad).enumerate() {
            if j.silent_for > 0 {
                return Err(ActuatorError::Fault {
                    joint: Some(i),
                    message: format!("device {} does not answer", j.id),
                });
            }
            let off = (j.shaft_rad() - q0).abs();
            if !self.on && off > self.opts.activate_within_rad {
                return Err(ActuatorError::Fault {
                    joint: Some(i),
                    message: format!(
                        "the shaft is at {:.3} rad, {off:.3} rad from the start {q0:.3} rad (at most {:.3}): \
                         move it closer by hand before the motors are switched on",
                        j.shaft_rad(),
                        self.opts.activate_within_rad
                    ),
                });
            }
        }
        // ACTIVATE resets the references to the measured motors: switch on (again) and check.
        // GET_ACTIVATE reports the flag as of the last 1 ms control cycle's end, so it is asked
        // after 2 ms, and again over a few more cycles.
        self.set_motors(true).map_err(Self::link)?;
        for i in 0..n {
            let id = self.joints[i].id;
            let on = self.confirm_motors(id, true).map_err(Self::link)?;
            if !on {
                self.set_motors(false).map_err(Self::link)?;
                return Err(ActuatorError::Fault {
                    joint: Some(i),
                    message: format!(
                        "device {id} did not confirm its motors on (GET_ACTIVATE): a sensor beyond +-26000 internal ticks refuses ACTIVATE, or it does not answer"
                    ),
                });
            }
        }
        // Ramp the motors from where they are to the start pose (d = 0) and wait until every
        // shaft is at rest; a load (gravity, friction, a preloaded spring) leaves a soft joint
        // off its start by an amount only a model would know, so shift the motors' mean by the
        // error left and wait again, until every shaft rests within the tolerance. Waiting for
        // rest before each correction keeps this stable however lightly damped the joints are.
        let mut m: Vec<[f64; 2]> = self.joints.iter().map(JointDevice::motors_rad).collect();
        let mut offset = vec![0.0; n];
        let step = self.opts.approach_speed_rad_per_s * self.opts.period_s;
        let max_steps = (self.opts.settle_timeout_s / self.opts.period_s).ceil() as u64;
        let window = ((REST_WINDOW_S / self.opts.period_s).ceil() as usize).max(2);
        let mut history: Vec<std::collections::VecDeque<f64>> =
            vec![std::collections::VecDeque::with_capacity(window); n];
        let mut wire = vec![[0i16; 2]; n];
        for _ in 0..max_steps {
            let t0 = Instant::now();
            self.check_running()?;
            let mut ramped = true;
            for (i, mi) in m.iter_mut().enumerate() {
                let target = q0_rad[i] + offset[i];
                for v in mi.iter_mut() {
                    *v += (target - *v).clamp(-step, step);
                    ramped &= (*v - target).abs() < 1e-12;
                }
                let j = &self.joints[i];
                wire[i] = [0, 1].map(|k| {
                    (j.motor_res.to_ticks(mi[k]) as i32).clamp(j.limits_wire[k][0], j.limits_wire[k][1]) as i16
                });
            }
            self.send_inputs(&wire).map_err(Self::link)?;
            self.pace(t0);
            self.measure_all().map_err(Self::link)?;
            if !ramped {
                history.iter_mut().for_each(std::collections::VecDeque::clear);
                continue;
            }
            for (h, j) in history.iter_mut().zip(&self.joints) {
                if h.len() == window {
                    h.pop_front();
                }
                h.push_back(j.shaft_rad());
            }
            let at_rest = history.iter().all(|h| {
                h.len() == window && {
                    let (lo, hi) = h.iter().fold((f64::MAX, f64::MIN), |(lo, hi), q| (lo.min(*q), hi.max(*q)));
                    hi - lo <= self.opts.settle_tolerance_rad
                }
            });
            if !at_rest || self.joints.iter().any(|j| j.silent_for > 0) {
                continue;
            }
            let errors: Vec<f64> = self.joints.iter().zip(q0_rad).map(|(j, q0)| q0 - j.shaft_rad()).collect();
            if errors.iter().all(|e| e.abs() <= self.opts.settle_tolerance_rad) {
                self.applied_r.copy_from_slice(q0_rad);
                self.altered = 0;
                self.stale.fill(0);
                return Ok(());
            }
            for (o, e) in offset.iter_mut().zip(&errors) {
                *o = (*o + e).clamp(-SETTLE_MAX_OFFSET_RAD, SETTLE_MAX_OFFSET_RAD);
            }
            history.iter_mut().for_each(std::collections::VecDeque::clear);
        }
        let worst = self
            .joints
            .iter()
            .zip(q0_rad)
            .enumerate()
            .map(|(i, (j, q0))| (i, (j.shaft_rad() - q0).abs()))
            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        Err(ActuatorError::Fault {
            joint: Some(worst.0),
            message: format!(
                "did not settle at the start pose within {} s: {:.4} rad off (motor mean corrected by {:.4} rad)",
                self.opts.settle_timeout_s, worst.1, offset[worst.0]
            ),
        })
    }

    fn read_joints(&mut self, out: &mut [f64]) -> Result<(), ActuatorError> {
        self.check_running()?;
        if out.len() != self.joints.len() {
            return Err(Self::wrong("joint readings", self.joints.len(), out.len()));
        }
        self.measure_all().map_err(Self::link)?;
        for (o, j) in out.iter_mut().zip(&self.joints) {
            *o = j.shaft_rad();
        }
        Ok(())
    }

    fn read_motors(&mut self, out: &mut [[f64; 2]]) -> Result<bool, ActuatorError> {
        for (o, j) in out.iter_mut().zip(&self.joints) {
            *o = j.motors_rad();
        }
        Ok(true)
    }

    fn command(&mut self, r: &[f64], d: &[f64]) -> Result<(), ActuatorError> {
        self.check_running()?;
        let n = self.joints.len();
        if r.len() != n || d.len() != n {
            return Err(Self::wrong("motor references r / stiffness inputs d", n, r.len().min(d.len())));
        }
        if !self.on {
            return Err(ActuatorError::Fault { joint: None, message: "the motors are off (no trial prepared)".into() });
        }
        let step = self.opts.max_motor_speed_rad_per_s * self.opts.period_s;
        let mut wire = Vec::with_capacity(n);
        for (i, j) in self.joints.iter().enumerate() {
            if !(r[i].is_finite() && d[i].is_finite()) {
                return Err(ActuatorError::Fault {
                    joint: Some(i),
                    message: format!("non-finite command r = {}, d = {}", r[i], d[i]),
                });
            }
            let mut altered = false;
            let dd = d[i].clamp(-j.max_stiffness_rad, j.max_stiffness_rad);
            altered |= dd != d[i];
            let mut m = [0i16; 2];
            for (k, target) in [r[i] + dd, r[i] - dd].into_iter().enumerate() {
                let prev = j.motor_res.to_rad(j.sent[k] as i32);
                let limited = prev + (target - prev).clamp(-step, step);
                altered |= (limited - target).abs() > 1e-12;
                let t = j.motor_res.to_ticks(limited) as i32;
                let c = t.clamp(j.limits_wire[k][0], j.limits_wire[k][1]);
                altered |= c != t;
                m[k] = c as i16;
            }
            if altered {
                self.altered += 1;
            }
            self.applied_r[i] = j.motor_res.to_rad((m[0] as i32 + m[1] as i32) / 2);
            wire.push(m);
        }
        self.send_inputs(&wire).map_err(Self::link)
    }

    fn applied_references(&self) -> Option<&[f64]> {
        Some(&self.applied_r)
    }

    fn advance(&mut self) -> Result<(), ActuatorError> {
        // Hardware: the wall clock lets the period pass.
        self.check_running()
    }

    fn altered_commands(&self) -> u64 {
        self.altered
    }

    fn stale_readings(&self) -> Option<&[u64]> {
        Some(&self.stale)
    }

    fn stop(&mut self) -> Result<(), ActuatorError> {
        if self.stopped || !self.on {
            return Ok(());
        }
        // Hold still where the motors are.
        let hold: Vec<[i16; 2]> = self.joints.iter().map(|j| [j.last[0], j.last[1]]).collect();
        self.send_inputs(&hold).map_err(Self::link)
    }

    fn halt(&mut self) -> Result<(), ActuatorError> {
        self.estop.store(true, Ordering::SeqCst);
        self.shutdown().map_err(Self::link)
    }
}

impl<P: Port> Drop for QbmoveBus<P> {
    fn drop(&mut self) {
        if let Err(err) = self.shutdown() {
            tracing::error!(%err, "could not switch the motors off");
        }
    }
}
