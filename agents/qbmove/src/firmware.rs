//! An emulated qbmove advanced, byte for byte as its firmware answers, with no I/O and no clock
//! of its own: bytes and the time go in ([`Device::receive`], [`Device::tick`]), reply bytes come
//! out, and the physics behind it sets what the encoders see ([`Device::set_positions`]) and reads
//! where the powered motors are driven ([`Device::motor_targets_rad`]).
//!
//! Emulated (each item follows the firmware function named):
//! - the receive state machine (`interruptions.c: interrupt_manager`): a frame starts after two
//!   consecutive `0x3A` in `WAIT_START`; `'?' '\r' '\n'` there dumps the info text with no id
//!   check; id 0 (broadcast) or the device's own id is "for me", any other is skipped by its
//!   `LEN`; `LEN` 0, 1 or above 128 drops the frame; a bad checksum gets no reply; there is no
//!   timeout (a truncated frame eats the bytes that follow);
//! - PING, GET_INFO (raw text), GET_PARAM_LIST index 0 (its wrong `LEN` byte and partial
//!   checksum included), ACTIVATE (references reset to the measured motor positions; refused,
//!   silently, when a sensor is beyond +-26000 internal ticks), GET_ACTIVATE, SET_INPUTS (negated,
//!   shifted by the resolution, clamped to the position limits), GET_MEASUREMENTS, SET_WATCHDOG;
//! - the 1 ms control cycle as far as GET_ACTIVATE sees it: it reports the on/off flag as of the
//!   last cycle's end, so right after ACTIVATE it may still report the old state;
//! - the watchdog (`main.c`): any received byte refreshes it; on expiry it only clears the
//!   software on/off flag that GET_ACTIVATE reports. **The motors stay powered and keep their last
//!   reference** (position control does not read the flag): a host that wants them off must send
//!   ACTIVATE 0;
//! - the encoders: 12 bits per revolution (`encoder_reading`), internal unit 65536 per revolution.
//!
//! Not emulated: setting parameters (GET_PARAM_LIST with an index), STORE and the other memory
//! commands, currents, calibration, control modes other than position. They get no reply here.
//!
//! Frame of the emulated joint: wire ticks are `+angle * 2^(15 - res) / pi` of the robot file's
//! joint angle, for both motors and the shaft (internally the firmware holds the negated value,
//! and so does this emulation, with the firmware's arithmetic shifts).

use crate::command::{
    ACTIVATE, GET_ACTIVATE, GET_INFO, GET_MEASUREMENTS, GET_PARAM_LIST, MAX_WATCHDOG, PING, SET_INPUTS, SET_WATCHDOG,
    WATCHDOG_CLOCK_HZ,
};
use crate::frame::{checksum, encode_into, HEADER, MAX_LEN};
use std::f64::consts::PI;

/// Which firmware is emulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FirmwareVersion {
    /// `QBADV v6.1.2`, the tree at the repository's head: 13 parameters.
    #[default]
    V6_1_2,
    /// `QBADV v6.1.6`: 14 parameters (a PWM rate limit), ACTIVATE maps any non-zero byte to 0x03.
    V6_1_6,
}

impl FirmwareVersion {
    fn text(self) -> &'static str {
        match self {
            Self::V6_1_2 => "QBADV v6.1.2",
            Self::V6_1_6 => "QBADV v6.1.6",
        }
    }
    fn params(self) -> u8 {
        match self {
            Self::V6_1_2 => 13,
            Self::V6_1_6 => 14,
        }
    }
}

/// An emulated device's stored parameters (`memInit`'s defaults unless set).
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceConfig {
    pub id: u8,
    pub firmware: FirmwareVersion,
    /// Resolutions of motor 1, motor 2 and the shaft, 0..=8 (default 1).
    pub resolutions: [u8; 3],
    /// Whether SET_INPUTS is clamped to the position limits (default yes).
    pub limits_active: bool,
    /// `[inf, sup]` of motors 1 and 2, internal ticks (65536 per revolution; default -+30000).
    pub limits_internal: [[i32; 2]; 2],
    /// The largest stiffness offset, internal ticks (default `3000 << res[0]`).
    pub max_stiffness_internal: i32,
    /// The watchdog setting at boot (default 250: enabled, with the counter's power-on period of
    /// 127 counts, about 5.2 s, until SET_WATCHDOG sets one).
    pub watchdog_at_boot: u8,
    /// Input mode (slot 5; default 0, references from the bus). Only reported: the emulated
    /// motors follow the bus's references whatever it says.
    pub input_mode: u8,
    /// Measurement multipliers (slot 9; default 1.0). Only reported.
    pub multipliers: [f32; 3],
    /// Startup activation (default no): the motors are powered at boot, as the firmware's
    /// `activate_on_startup` does.
    pub startup_activation: bool,
    /// Set by Pliant's emulator (`emulator::Emulator`, with the `emulator` feature): an `Emulator: pliant <clock>`
    /// line at the end of the info text (`lockstep` or `realtime`), how the driver tells an
    /// emulator whose physics waits for the bus from a device on the wall clock. Real firmware
    /// prints no such line.
    pub emulator: Option<&'static str>,
}

impl DeviceConfig {
    /// `memInit`'s defaults for device `id`.
    pub fn new(id: u8) -> Self {
        Self {
            id,
            firmware: FirmwareVersion::default(),
            resolutions: [1, 1, 1],
            limits_active: true,
            limits_internal: [[-30000, 30000], [-30000, 30000]],
            max_stiffness_internal: 3000 << 1,
            watchdog_at_boot: 250,
            input_mode: 0,
            multipliers: [1.0; 3],
            startup_activation: false,
            emulator: None,
        }
    }
}

/// The info line of Pliant's emulator, followed by its clock (`lockstep` or `realtime`).
pub const EMULATOR_INFO_PREFIX: &str = "Emulator: pliant";

/// Receive states (`globals.h`: `WAIT_START` .. `UNLOAD`).
#[derive(Debug, Clone)]
enum Rx {
    WaitStart { window: [u8; 3] },
    WaitId,
    WaitLength { for_me: bool },
    Receive { len: usize, buf: Vec<u8> },
    Unload { left: usize },
}

/// What the device counted (a subset of GET_COUNTERS, plus what the firmware does not count).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeviceCounts {
    pub frames_for_me: u64,
    pub bad_checksums: u64,
    pub dropped_lengths: u64,
    pub set_inputs: u64,
    pub get_measurements: u64,
    pub activations: u64,
    pub watchdog_expiries: u64,
    pub unhandled: u64,
}

/// One emulated device (see the module docs).
#[derive(Debug, Clone)]
pub struct Device {
    cfg: DeviceConfig,
    rx: Rx,
    /// `g_ref.onoff`, what GET_ACTIVATE reports: `g_refNew.onoff` as of the last 1 ms control
    /// cycle's end (`function_scheduler` copies `g_refNew` to `g_ref` there).
    onoff: u8,
    /// `g_refNew.onoff`.
    onoff_new: u8,
    /// The control cycle (1 ms) last ended.
    cycle: i64,
    /// The `MOTOR_ON_OFF` register: whether the motors are driven.
    powered: bool,
    /// Motor references, internal ticks.
    refs: [i32; 2],
    /// Measured positions (motor 1, motor 2, shaft), internal ticks.
    meas: [i32; 3],
    /// Watchdog period, s (`None`: disabled), and when it was last refreshed.
    watchdog_s: Option<f64>,
    refreshed_at_s: f64,
    counts: DeviceCounts,
}

/// Bytes of the parameter list's tail the firmware's `UART_RS485_ClearTxBuffer` drops (see
/// `param_list`; read in the firmware and its UART driver, not measured on a device).
pub const PARAM_LIST_TAIL_LOST: usize = 3;
/// The ACTIVATE refusal threshold (`cmd_activate`), internal ticks.
const ACTIVATE_LIMIT: i32 = 26000;
/// Internal ticks per radian (65536 per revolution).
const INTERNAL_PER_RAD: f64 = 32768.0 / PI;

impl Device {
    /// A device just powered on at time `now_s`, its encoders at 0, its motors off (on with
    /// [`DeviceConfig::startup_activation`]).
    pub fn new(cfg: DeviceConfig, now_s: f64) -> Self {
        let watchdog_s = (cfg.watchdog_at_boot != 0).then_some(127.0 / WATCHDOG_CLOCK_HZ);
        let on = if cfg.startup_activation { 0x03 } else { 0 };
        Self {
            powered: cfg.startup_activation,
            cfg,
            rx: Rx::WaitStart { window: [0; 3] },
            onoff: on,
            onoff_new: on,
            cycle: (now_s * 1000.0).floor() as i64,
            refs: [0; 2],
            meas: [0; 3],
            watchdog_s,
            refreshed_at_s: now_s,
            counts: DeviceCounts::default(),
        }
    }

    pub fn id(&self) -> u8 {
        self.cfg.id
    }

    pub fn config(&self) -> &DeviceConfig {
        &self.cfg
    }

    pub fn counts(&self) -> DeviceCounts {
        self.counts
    }

    /// Whether the motors are driven (the `MOTOR_ON_OFF` register, not the reported flag).
    pub fn powered(&self) -> bool {
        self.powered
    }

    /// What the encoders see: motor angles and the shaft's, rad in the joint frame. Quantised to
    /// 12 bits per revolution and held in the firmware's internal (negated) form.
    pub fn set_positions(&mut self, motors_rad: [f64; 2], shaft_rad: f64) {
        let q = |rad: f64| -> i32 {
            // 4096 counts per revolution, scaled to 65536 (16 internal ticks per count).
            let counts = (rad / (2.0 * PI) * 4096.0).floor();
            let counts = if counts.is_finite() { counts.clamp(-1e8, 1e8) } else { 0.0 };
            -((counts as i64 * 16).clamp(-(i32::MAX as i64), i32::MAX as i64) as i32)
        };
        self.meas = [q(motors_rad[0]), q(motors_rad[1]), q(shaft_rad)];
    }

    /// Where the motors are driven, rad in the joint frame: `None` while they are off.
    pub fn motor_targets_rad(&self) -> Option<[f64; 2]> {
        self.powered.then(|| [-self.refs[0] as f64 / INTERNAL_PER_RAD, -self.refs[1] as f64 / INTERNAL_PER_RAD])
    }

    /// Lets time pass to `now_s`: the watchdog may expire (see the module docs).
    pub fn tick(&mut self, now_s: f64) {
        if let Some(period) = self.watchdog_s {
            if now_s - self.refreshed_at_s > period && self.onoff_new != 0 {
                self.onoff_new = 0;
                self.counts.watchdog_expiries += 1;
            }
        }
        let cycle = (now_s * 1000.0).floor() as i64;
        if cycle != self.cycle {
            self.cycle = cycle;
            self.onoff = self.onoff_new;
        }
    }

    /// One byte from the bus at `now_s`; any reply is appended to `out`. Bytes this device sent
    /// itself are not fed back (the transceiver's echo is not emulated).
    pub fn receive(&mut self, byte: u8, now_s: f64, out: &mut Vec<u8>) {
        self.tick(now_s);
        self.refreshed_at_s = now_s;
        let rx = std::mem::replace(&mut self.rx, Rx::WaitStart { window: [0; 3] });
        self.rx = match rx {
            Rx::WaitStart { window } => {
                let window = [window[1], window[2], byte];
                if window[1..] == HEADER {
                    Rx::WaitId
                } else if window == [b'?', b'\r', b'\n'] {
                    self.info(out);
                    Rx::WaitStart { window: [0; 3] }
                } else {
                    Rx::WaitStart { window }
                }
            }
            Rx::WaitId => Rx::WaitLength { for_me: byte == self.cfg.id || byte == 0 },
            Rx::WaitLength { for_me } => {
                if byte <= 1 || byte > MAX_LEN {
                    self.counts.dropped_lengths += 1;
                    Rx::WaitStart { window: [0; 3] }
                } else if for_me {
                    Rx::Receive { len: byte as usize, buf: Vec::with_capacity(byte as usize) }
                } else {
                    Rx::Unload { left: byte as usize }
                }
            }
            Rx::Receive { len, mut buf } => {
                buf.push(byte);
                if buf.len() == len {
                    self.process(&buf, out);
                    Rx::WaitStart { window: [0; 3] }
                } else {
                    Rx::Receive { len, buf }
                }
            }
            Rx::Unload { left } if left > 1 => Rx::Unload { left: left - 1 },
            Rx::Unload { .. } => Rx::WaitStart { window: [0; 3] },
        };
    }

    /// `commProcess`: `packet` is `CMD DATA... CHK`.
    fn process(&mut self, packet: &[u8], out: &mut Vec<u8>) {
        let (body, chk) = packet.split_at(packet.len() - 1);
        if checksum(body) != chk[0] {
            self.counts.bad_checksums += 1;
            return;
        }
        self.counts.frames_for_me += 1;
        let (cmd, data) = (body[0], &body[1..]);
        // The firmware reads fixed offsets of its receive buffer whatever LEN said; a short frame
        // reads its checksum and stale bytes there. Here the missing bytes read as the checksum
        // and then 0xFF.
        let at = |i: usize| -> u8 { data.get(i).copied().unwrap_or(if i == data.len() { chk[0] } else { 0xFF }) };
        let id = self.cfg.id;
        match cmd {
            PING => reply(id, PING, &[], out),
            GET_INFO => {
                if u16::from_be_bytes([at(0), at(1)]) == 0 {
                    self.info(out);
                }
            }
            GET_PARAM_LIST => {
                if u16::from_be_bytes([at(0), at(1)]) == 0 {
                    self.param_list(out);
                }
            }
            ACTIVATE => {
                self.counts.activations += 1;
                // g_refNew.onoff keeps the byte sent; v6.1.6 writes 0x03 to the motor register
                // for any non-zero byte, v6.1.2 the byte itself (bit assignment unknown: any
                // non-zero value powers both motors here).
                let mut onoff = at(0);
                self.refs = [self.meas[0], self.meas[1]];
                if self.meas.iter().any(|m| m.unsigned_abs() > ACTIVATE_LIMIT as u32) {
                    onoff = 0;
                }
                self.onoff_new = onoff;
                self.powered = onoff != 0;
            }
            GET_ACTIVATE => reply(id, GET_ACTIVATE, &[self.onoff], out),
            SET_INPUTS => {
                self.counts.set_inputs += 1;
                for i in 0..2 {
                    let wire = i16::from_be_bytes([at(2 * i), at(2 * i + 1)]) as i32;
                    let mut r = -wire << self.cfg.resolutions[i];
                    if self.cfg.limits_active {
                        // Two `if`s, inf first (so sup wins if they cross).
                        let [inf, sup] = self.cfg.limits_internal[i];
                        if r < inf {
                            r = inf;
                        }
                        if r > sup {
                            r = sup;
                        }
                    }
                    self.refs[i] = r;
                }
            }
            GET_MEASUREMENTS => {
                self.counts.get_measurements += 1;
                let mut data = [0u8; 6];
                for i in 0..3 {
                    let wire = (-(self.meas[i] >> self.cfg.resolutions[i])) as i16;
                    data[2 * i..2 * i + 2].copy_from_slice(&wire.to_be_bytes());
                }
                reply(id, GET_MEASUREMENTS, &data, out);
            }
            SET_WATCHDOG => {
                let v = at(0).min(MAX_WATCHDOG);
                self.watchdog_s = (v != 0).then(|| crate::command::watchdog_timeout_s(v));
            }
            _ => self.counts.unhandled += 1,
        }
    }

    /// Wire ticks of internal value `v` at sensor `i`'s resolution (the firmware's `-(v >> res)`).
    fn wire(&self, v: i32, i: usize) -> i32 {
        -(v >> self.cfg.resolutions[i])
    }

    /// `infoPrepare` + `UART_RS485_PutString`: the text, unframed.
    fn info(&self, out: &mut Vec<u8>) {
        let c = &self.cfg;
        let yes_no = |b: bool| if b { "YES" } else { "NO" };
        let mut s = String::with_capacity(1100);
        let mut line = |l: &str| {
            s.push_str(l);
            s.push_str("\r\n");
        };
        line("");
        line(&format!("Firmware version: {}.\r\n", c.firmware.text()));
        line("DEVICE INFO");
        line(&format!("ID: {}", c.id));
        line("Number of sensors: 3");
        line("PWM Limit: 100");
        line("");
        line("MOTOR INFO");
        line(&format!(
            "Motor references - Position: {} {} ",
            -(self.refs[0] >> c.resolutions[0]),
            -(self.refs[1] >> c.resolutions[1])
        ));
        line(&format!("Motor enabled: {}", yes_no(self.onoff & 0x03 != 0)));
        line("");
        line("MEASUREMENTS INFO");
        line("Sensor value:");
        for i in 0..3 {
            line(&format!("{} -> {}", i + 1, self.wire(self.meas[i], i)));
        }
        line("Voltage (mV): 24000");
        line("Current 1 (mA): 0");
        line("Current 2 (mA): 0");
        line("");
        line("DEVICE PARAMETERS");
        line("PID Controller:");
        for (k, v) in [("P", -0.1), ("I", 0.0), ("D", -0.8)] {
            line(&format!("{k} -> {v:.6}"));
        }
        line("Current PID Controller:");
        for (k, v) in [("P", 3.0), ("I", 0.0), ("D", 0.0)] {
            line(&format!("{k} -> {v:.6}"));
        }
        line("");
        line(&format!("Startup activation: {}", yes_no(c.startup_activation)));
        line("Input mode: USB");
        line("Control Mode: Position");
        line("Sensor resolution:");
        for i in 0..3 {
            line(&format!("{} -> {}", i + 1, c.resolutions[i]));
        }
        line("Measurement Offset:");
        for i in 0..3 {
            line(&format!("{} -> 0", i + 1));
        }
        line("Measurement Multiplier:");
        for i in 0..3 {
            line(&format!("{} -> {:.6}", i + 1, 1.0));
        }
        line(&format!("Position limit active: {}", u8::from(c.limits_active)));
        for i in 0..2 {
            let [inf, sup] = c.limits_internal[i];
            line(&format!(
                "Position limit motor {}: inf -> {}  sup -> {}",
                i + 1,
                inf >> c.resolutions[i],
                sup >> c.resolutions[i]
            ));
        }
        line(&format!("Max stiffness: {}", c.max_stiffness_internal >> c.resolutions[0]));
        line("Current limit: 1500");
        if c.firmware == FirmwareVersion::V6_1_6 {
            line("Max pwm rate: 100");
        }
        line("debug: 0");
        if let Some(clock) = c.emulator {
            line(&format!("{EMULATOR_INFO_PREFIX} {clock}"));
        }
        out.extend_from_slice(s.as_bytes());
    }

    /// `get_param_list(0)`: the long packet, with the firmware's wrong `LEN` byte and partial
    /// checksum.
    fn param_list(&self, out: &mut Vec<u8>) {
        let c = &self.cfg;
        let count = c.firmware.params();
        let len = crate::command::param_list_len(count).unwrap_or(1151);
        let mut p = vec![0u8; len];
        p[0] = GET_PARAM_LIST;
        p[1] = count;
        let mut slot = |k: usize, ty: u8, values: &[u8], name: &str| {
            let base = 2 + 50 * (k - 1);
            p[base] = ty;
            p[base + 1] = match ty {
                5 => (values.len() / 4) as u8,
                3 => (values.len() / 2) as u8,
                7 => (values.len() / 4) as u8,
                _ => values.len() as u8,
            };
            p[base + 2..base + 2 + values.len()].copy_from_slice(values);
            let n = base + 2 + values.len();
            p[n..n + name.len()].copy_from_slice(name.as_bytes());
        };
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_be_bytes()).collect::<Vec<u8>>();
        slot(1, 2, &[c.id], "1 - Device ID:");
        slot(2, 7, &f32s(&[0.0234, 0.0, 0.0]), "2 - Position PID [P, I, D]:");
        slot(3, 7, &f32s(&[0.0, 0.0, 0.0]), "3 - Current PID [P, I, D]:");
        slot(4, 0, &[0], "4 - Startup Activation: NO");
        slot(5, 0, &[c.input_mode], "5 - Input mode:");
        slot(6, 0, &[0], "6 - Control mode:");
        slot(7, 2, &c.resolutions, "7 - Resolutions:");
        slot(8, 3, &[0; 6], "8 - Measurement Offsets:");
        slot(9, 7, &f32s(&c.multipliers), "9 - Multipliers:");
        slot(10, 0, &[u8::from(c.limits_active)], "10 - Pos. limit active:");
        let mut limits = Vec::with_capacity(16);
        for i in 0..2 {
            for v in c.limits_internal[i] {
                limits.extend_from_slice(&(v >> c.resolutions[i]).to_be_bytes());
            }
        }
        slot(11, 5, &limits, "11 - Pos. limits [inf, sup]:");
        slot(12, 5, &[0; 8], "12 - Max steps [neg, pos]:");
        slot(13, 3, &1500i16.to_be_bytes(), "13 - Current limit:");
        if count == 14 {
            slot(14, 2, &[100], "14 - Max PWM rate:");
        }
        p[len - 1] = checksum(&p[..crate::command::param_list_checksum_span(len)]);
        out.extend_from_slice(&HEADER);
        out.push(self.cfg.id);
        out.push(len as u8);
        // `commWrite` returns once one byte has left the shift register, and `get_param_list`
        // then clears the transmit FIFO (4 bytes, 3 of them not yet sent): the tail is lost.
        out.extend_from_slice(&p[..len - PARAM_LIST_TAIL_LOST]);
    }
}

fn reply(id: u8, cmd: u8, data: &[u8], out: &mut Vec<u8>) {
    // Every reply here is short.
    let _ = encode_into(id, cmd, data, out);
}

/// Several emulated devices on one bus: every device hears every byte (the host's and the other
/// devices' replies, as on a real RS-485 line).
#[derive(Debug, Clone)]
pub struct EmulatedBus {
    devices: Vec<Device>,
    /// Devices unplugged: they hear nothing and say nothing.
    unplugged: Vec<bool>,
}

impl EmulatedBus {
    pub fn new(devices: Vec<Device>) -> Self {
        let unplugged = vec![false; devices.len()];
        Self { devices, unplugged }
    }

    /// Every device says in its info text that it is Pliant's emulator on `clock`
    /// ([`DeviceConfig::emulator`]).
    pub fn mark_emulated(&mut self, clock: &'static str) {
        for d in &mut self.devices {
            d.cfg.emulator = Some(clock);
        }
    }

    /// Unplugs (or plugs back) device `id`, as a broken cable would: it hears and says nothing.
    pub fn set_unplugged(&mut self, id: u8, unplugged: bool) {
        for (d, u) in self.devices.iter().zip(self.unplugged.iter_mut()) {
            if d.id() == id {
                *u = unplugged;
            }
        }
    }

    pub fn devices(&self) -> &[Device] {
        &self.devices
    }

    pub fn devices_mut(&mut self) -> &mut [Device] {
        &mut self.devices
    }

    /// Bytes from the host at `now_s`; the replies are appended to `out`, in the order the
    /// devices sent them.
    pub fn receive(&mut self, bytes: &[u8], now_s: f64, out: &mut Vec<u8>) {
        let mut replies: Vec<Vec<u8>> = vec![Vec::new(); self.devices.len()];
        for &b in bytes {
            for ((dev, r), off) in self.devices.iter_mut().zip(replies.iter_mut()).zip(&self.unplugged) {
                r.clear();
                if !off {
                    dev.receive(b, now_s, r);
                }
            }
            for i in 0..replies.len() {
                if replies[i].is_empty() {
                    continue;
                }
                // The other devices hear this reply too.
                for (j, other) in self.devices.iter_mut().enumerate() {
                    if j != i && !self.unplugged[j] {
                        let mut ignored = Vec::new();
                        for &rb in &replies[i] {
                            other.receive(rb, now_s, &mut ignored);
                        }
                    }
                }
                out.extend_from_slice(&replies[i]);
            }
        }
    }

    /// Lets time pass to `now_s` on every device.
    pub fn tick(&mut self, now_s: f64) {
        for d in &mut self.devices {
            d.tick(now_s);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::command::{parse_info, parse_measurements, parse_params, set_inputs_into};
    use crate::frame::{Decoder, Frame};

    fn send(bus: &mut EmulatedBus, frame: Frame, now_s: f64) -> Vec<u8> {
        let mut out = Vec::new();
        bus.receive(&frame.encode().unwrap(), now_s, &mut out);
        out
    }

    #[test]
    fn ping_measurements_and_the_wire_sign() {
        let mut bus = EmulatedBus::new(vec![Device::new(DeviceConfig::new(1), 0.0)]);
        assert_eq!(send(&mut bus, Frame::new(1, PING, []), 0.0), [0x3A, 0x3A, 0x01, 0x02, 0x00, 0x00]);
        assert!(send(&mut bus, Frame::new(2, PING, []), 0.0).is_empty(), "another id");
        bus.devices_mut()[0].set_positions([0.5, -0.5], 0.25);
        let (frames, _) = Decoder::decode_all(&send(&mut bus, Frame::new(1, GET_MEASUREMENTS, []), 0.0));
        let m = parse_measurements(&frames[0]).unwrap();
        // res 1: 16384 ticks per pi rad, 16 internal ticks per encoder count.
        let r = crate::Resolution::new(1).unwrap();
        for (got, rad) in m.iter().zip([0.5, -0.5, 0.25]) {
            assert!((r.to_rad(*got as i32) - rad).abs() < 2.0 * PI / 4096.0, "{got} vs {rad}");
        }
    }

    #[test]
    fn activate_resets_references_and_inputs_before_it_are_lost() {
        let mut bus = EmulatedBus::new(vec![Device::new(DeviceConfig::new(1), 0.0)]);
        bus.devices_mut()[0].set_positions([0.1, 0.1], 0.1);
        let mut out = Vec::new();
        set_inputs_into(1, 5000, -5000, &mut out);
        let mut replies = Vec::new();
        bus.receive(&out, 0.0, &mut replies);
        assert!(replies.is_empty(), "SET_INPUTS has no reply");
        assert_eq!(bus.devices()[0].motor_targets_rad(), None);
        assert!(send(&mut bus, Frame::new(1, ACTIVATE, [0x03]), 0.0).is_empty());
        let t = bus.devices()[0].motor_targets_rad().unwrap();
        assert!((t[0] - 0.1).abs() < 0.002 && (t[1] - 0.1).abs() < 0.002, "{t:?}");
        // Within the same 1 ms control cycle GET_ACTIVATE still reports the old state.
        let (frames, _) = Decoder::decode_all(&send(&mut bus, Frame::new(1, GET_ACTIVATE, []), 0.0005));
        assert_eq!(frames[0].data, [0x00]);
        let (frames, _) = Decoder::decode_all(&send(&mut bus, Frame::new(1, GET_ACTIVATE, []), 0.0015));
        assert_eq!(frames[0].data, [0x03]);
    }

    #[test]
    fn the_watchdog_clears_the_flag_but_the_motors_stay_on() {
        let mut bus = EmulatedBus::new(vec![Device::new(DeviceConfig::new(1), 0.0)]);
        send(&mut bus, Frame::new(1, SET_WATCHDOG, [50]), 0.0);
        send(&mut bus, Frame::new(1, ACTIVATE, [0x03]), 0.0);
        bus.tick(0.5);
        assert!(bus.devices()[0].powered());
        bus.tick(1.5);
        let (frames, _) = Decoder::decode_all(&send(&mut bus, Frame::new(1, GET_ACTIVATE, []), 1.5));
        assert_eq!(frames[0].data, [0x00], "expired: the flag is cleared");
        assert!(bus.devices()[0].powered(), "but the motors are still driven");
        assert_eq!(bus.devices()[0].counts().watchdog_expiries, 1);
    }

    #[test]
    fn info_and_parameters_parse_for_both_firmware_versions() {
        for fw in [FirmwareVersion::V6_1_2, FirmwareVersion::V6_1_6] {
            let mut cfg = DeviceConfig::new(7);
            cfg.firmware = fw;
            cfg.resolutions = [2, 2, 3];
            let mut bus = EmulatedBus::new(vec![Device::new(cfg, 0.0)]);
            let text = send(&mut bus, Frame::new(7, GET_INFO, [0, 0]), 0.0);
            let info = parse_info(std::str::from_utf8(&text).unwrap()).unwrap();
            assert_eq!(info.max_stiffness_ticks, 3000 << 1 >> 2);
            assert_eq!(info.id, 7);
            // A device on its own (no emulator around it) names none, as real firmware.
            assert_eq!(info.emulator, None);
            let raw = send(&mut bus, Frame::new(7, GET_PARAM_LIST, [0, 0]), 0.0);
            // LEN is the whole packet's length mod 256; its last bytes never leave.
            assert_eq!(raw[3], (raw.len() - 4 + PARAM_LIST_TAIL_LOST) as u8);
            let params = parse_params(&raw[4..]).unwrap();
            // Were the tail sent, its last byte would be the XOR of the first 126 / 176 bytes:
            // checked when present.
            let len = crate::command::param_list_len(raw[5]).unwrap();
            let mut whole = raw[4..].to_vec();
            whole.resize(len, 0);
            whole[len - 1] = checksum(&whole[..crate::command::param_list_checksum_span(len)]);
            assert_eq!(parse_params(&whole).unwrap(), params);
            whole[len - 1] ^= 1;
            assert!(parse_params(&whole).is_err());
            assert!(parse_params(&raw[4..500]).is_err(), "cut before slot 11");
            assert_eq!(params.resolutions.map(|r| r.get()), [2, 2, 3]);
            assert_eq!(params.limits_internal, [[-7500, 7500], [-7500, 7500]]);
            assert_eq!(params.id, 7);
            assert!(params.limits_active);
        }
    }

    #[test]
    fn two_devices_share_the_bus_and_broadcast_reaches_both() {
        let mut bus =
            EmulatedBus::new(vec![Device::new(DeviceConfig::new(1), 0.0), Device::new(DeviceConfig::new(2), 0.0)]);
        send(&mut bus, Frame::new(0, ACTIVATE, [0x03]), 0.0);
        assert!(bus.devices().iter().all(Device::powered));
        let (frames, _) = Decoder::decode_all(&send(&mut bus, Frame::new(2, PING, []), 0.0));
        assert_eq!(frames, vec![Frame::new(2, PING, [])]);
        // A broadcast PING: both answer (their replies would collide on a real line).
        let (frames, _) = Decoder::decode_all(&send(&mut bus, Frame::new(0, PING, []), 0.0));
        assert_eq!(frames.len(), 2);
    }

    #[test]
    fn limits_clamp_set_inputs() {
        let mut bus = EmulatedBus::new(vec![Device::new(DeviceConfig::new(1), 0.0)]);
        send(&mut bus, Frame::new(1, ACTIVATE, [0x03]), 0.0);
        let mut out = Vec::new();
        set_inputs_into(1, 20000, -20000, &mut out);
        bus.receive(&out, 0.0, &mut Vec::new());
        let t = bus.devices()[0].motor_targets_rad().unwrap();
        // +-30000 internal ticks.
        assert!((t[0] - 30000.0 / INTERNAL_PER_RAD).abs() < 1e-9 && (t[1] + 30000.0 / INTERNAL_PER_RAD).abs() < 1e-9);
    }
}
