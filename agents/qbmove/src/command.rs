//! The commands a driver needs, their requests and the parsing of their replies, as the qbmove
//! advanced firmware (`qbmove_adv_firmware.cydsn/`, v6.1.2 and v6.1.6) implements them. Each item
//! names the firmware function it follows; `command_processing.c` unless said otherwise.
//!
//! Which commands reply, and how:
//!
//! | command | code | reply |
//! |---|---|---|
//! | PING | 0x00 | the frame `ID, CMD 0x00, no data` (`cmd_ping`) |
//! | GET_INFO | 0x06 + `u16` info type 0 | **raw ASCII text, not a frame**, ended only by silence (`infoGet`, `infoPrepare`); no reply without the two data bytes |
//! | GET_PARAM_LIST | 0x0C + `u16` index 0 | one long packet whose `LEN` byte is wrong (its length mod 256) and whose last byte is the XOR of only the first 126 (v6.1.2) or 176 (v6.1.6) payload bytes (`get_param_list`; `LCRChecksum` takes a `uint8` length) |
//! | ACTIVATE | 0x80 + `u8` (0x03 on, 0x00 off) | none (`cmd_activate`) |
//! | GET_ACTIVATE | 0x81 | a frame with one byte, the motors' on/off flag (`cmd_get_activate`) |
//! | SET_INPUTS | 0x82 + `i16` motor 1, `i16` motor 2 | none (`cmd_set_inputs`) |
//! | GET_MEASUREMENTS | 0x84 | a frame with `i16` motor 1, motor 2, output shaft (`cmd_get_measurements`) |
//! | SET_WATCHDOG | 0x8F + `u8` | none (`cmd_set_watchdog`) |
//!
//! An acknowledgement (for commands this driver does not send: STORE_PARAMS, SET_ZEROS, ...) is
//! the frame `CMD = 1, data [1]` for OK and `CMD = 0, data [0]` for an error, byte for byte the
//! same as a PING reply (`sendAcknowledgment`): the "command" byte is the ACK value, not the
//! command acknowledged. Unknown commands and frames with a bad checksum get no reply at all.
//!
//! The broadcast id 0 is accepted by every device, **and every device replies to it with its own
//! id** (`interrupt_manager`, state `WAIT_ID`; `commWrite`): on a bus of several devices the
//! replies collide. This driver sends broadcast frames only for commands without a reply.

use crate::frame::{encode_into, Frame};
use crate::units::Resolution;

pub const PING: u8 = 0x00;
pub const GET_INFO: u8 = 0x06;
pub const GET_PARAM_LIST: u8 = 0x0C;
pub const ACTIVATE: u8 = 0x80;
pub const GET_ACTIVATE: u8 = 0x81;
pub const SET_INPUTS: u8 = 0x82;
pub const GET_MEASUREMENTS: u8 = 0x84;
pub const SET_WATCHDOG: u8 = 0x8F;
/// 0x90 + `u8` divider: 13 for 460,800 baud, anything else 2,000,000; no reply, not stored.
pub const SET_BAUDRATE: u8 = 0x90;
/// The id every device accepts (and answers, with its own id).
pub const BROADCAST_ID: u8 = 0;
/// ACTIVATE's data byte for both motors on (the value both qbAPI versions send).
pub const MOTORS_ON: u8 = 0x03;
/// The watchdog's largest setting (`globals.h: MAX_WATCHDOG_TIMER`), about 5 s.
pub const MAX_WATCHDOG: u8 = 250;

/// Appends request `cmd` with `data` for device `id` (every request here is short enough).
pub fn request_into(id: u8, cmd: u8, data: &[u8], out: &mut Vec<u8>) {
    // Every request this module builds carries at most 4 data bytes.
    debug_assert!(data.len() <= 4);
    let _ = encode_into(id, cmd, data, out);
}

/// The SET_INPUTS request: motor references in wire ticks (big-endian `i16`).
pub fn set_inputs_into(id: u8, m1: i16, m2: i16, out: &mut Vec<u8>) {
    let [a, b] = m1.to_be_bytes();
    let [c, d] = m2.to_be_bytes();
    request_into(id, SET_INPUTS, &[a, b, c, d], out);
}

/// A GET_MEASUREMENTS reply: `[motor 1, motor 2, output shaft]` in wire ticks.
pub fn parse_measurements(frame: &Frame) -> Option<[i16; 3]> {
    if frame.cmd != GET_MEASUREMENTS || frame.data.len() != 6 {
        return None;
    }
    let v = |i: usize| i16::from_be_bytes([frame.data[2 * i], frame.data[2 * i + 1]]);
    Some([v(0), v(1), v(2)])
}

/// The watchdog setting for a timeout of about `seconds` (the firmware counts `v x 20 ms` at
/// 24.4 Hz: `cmd_set_watchdog` sets the period to `(v * 500) >> 10` counts), at least 3 (1 and 2
/// give a period of 0 counts) and at most [`MAX_WATCHDOG`]; 0 disables it.
pub fn watchdog_setting(seconds: f64) -> u8 {
    if !(seconds > 0.0) {
        return 0;
    }
    (seconds / 0.020).round().clamp(3.0, MAX_WATCHDOG as f64) as u8
}

/// The watchdog's timeout for setting `v`, s (0 when disabled).
pub fn watchdog_timeout_s(v: u8) -> f64 {
    let v = v.min(MAX_WATCHDOG) as u32;
    ((v * 2 * 250) >> 10) as f64 / WATCHDOG_CLOCK_HZ
}

/// The watchdog counter's clock (`WATCHDOG_CLK`, MASTER_CLK / 4096), Hz.
pub const WATCHDOG_CLOCK_HZ: f64 = 24.414;

/// Why a reply could not be understood.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ReplyError {
    #[error("GET_INFO text has no line `{0}`")]
    MissingInfo(&'static str),
    #[error("GET_INFO line `{line}`: {why}")]
    BadInfo { line: String, why: &'static str },
    #[error("parameter list: {0}")]
    BadParams(String),
}

/// What GET_INFO's text says (`infoPrepare`), the parts a driver uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    /// `Firmware version: ...` without the trailing dot.
    pub firmware: String,
    /// `ID: %d`.
    pub id: u8,
    /// `Max stiffness: %d`: the largest stiffness offset, wire ticks of motor 1's resolution
    /// (`(int)g_mem.max_stiffness >> g_mem.res[0]`).
    pub max_stiffness_ticks: i32,
    /// `Motor enabled: YES|NO`.
    pub motors_enabled: bool,
    /// `Emulator: pliant <clock>`: Pliant's emulator, and its clock (`lockstep`: its physics
    /// waits for the bus); `None` for real firmware.
    pub emulator: Option<String>,
}

/// Parses GET_INFO's text: the lines `Firmware version:`, `ID:`, `Max stiffness:` and
/// `Motor enabled:` must be there; the max stiffness has no fallback.
pub fn parse_info(text: &str) -> Result<DeviceInfo, ReplyError> {
    let line = |prefix: &'static str| -> Result<&str, ReplyError> {
        text.lines()
            .map(str::trim)
            .find_map(|l| l.strip_prefix(prefix))
            .map(str::trim)
            .ok_or(ReplyError::MissingInfo(prefix))
    };
    let firmware = line("Firmware version:")?.trim_end_matches('.').to_string();
    let id_text = line("ID:")?;
    let id = id_text
        .parse::<u8>()
        .map_err(|_| ReplyError::BadInfo { line: format!("ID: {id_text}"), why: "not an id 0..=255" })?;
    let stiff_text = line("Max stiffness:")?;
    let max_stiffness_ticks = stiff_text
        .parse::<i32>()
        .ok()
        .filter(|v| *v > 0)
        .ok_or(ReplyError::BadInfo { line: format!("Max stiffness: {stiff_text}"), why: "not a positive integer" })?;
    let enabled = line("Motor enabled:")?;
    let motors_enabled = match enabled {
        "YES" => true,
        "NO" => false,
        _ => return Err(ReplyError::BadInfo { line: format!("Motor enabled: {enabled}"), why: "neither YES nor NO" }),
    };
    let emulator = text
        .lines()
        .map(str::trim)
        .find_map(|l| l.strip_prefix(crate::firmware::EMULATOR_INFO_PREFIX))
        .map(|clock| clock.trim().to_string());
    Ok(DeviceInfo { firmware, id, max_stiffness_ticks, motors_enabled, emulator })
}

/// Parameter slot `k` (1-based) starts at payload byte `2 + 50 (k - 1)` (`commands.h:
/// PARAM_BYTE_SLOT`): type, count, values (big-endian), then its name.
const PARAM_SLOT: usize = 50;
/// The parameter list's bytes this driver reads: slots 1 to 11.
const PARAMS_NEEDED: usize = 2 + PARAM_SLOT * 11;
/// Slot types (`commands.h: TYPE_*`).
const TYPE_FLAG: u8 = 0;
const TYPE_UINT8: u8 = 2;
const TYPE_INT32: u8 = 5;
const TYPE_FLOAT: u8 = 7;

/// The payload length (from `CMD` to the last byte) of GET_PARAM_LIST's reply for a device with
/// `params` parameters: 1151 for 13 (v6.1.2), 1201 for 14 (v6.1.6).
pub fn param_list_len(params: u8) -> Option<usize> {
    match params {
        13 => Some(1151),
        14 => Some(1201),
        _ => None,
    }
}

/// How many leading payload bytes the last byte of the parameter list XORs: the firmware passes
/// `len - 1` to `LCRChecksum`, whose length is a `uint8` (so 1150 becomes 126, 1200 becomes 176).
pub fn param_list_checksum_span(len: usize) -> usize {
    (len - 1) % 256
}

/// What GET_PARAM_LIST says (`get_param_list`), the parts a driver uses.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceParams {
    /// Number of parameters (13 or 14).
    pub count: u8,
    /// Slot 1: the device id.
    pub id: u8,
    /// Slot 5: input mode (0: references from the bus; 1: from the shaft sensor, which makes the
    /// motors follow the shaft and ignore SET_INPUTS).
    pub input_mode: u8,
    /// Slot 9: measurement multipliers of motor 1, motor 2 and the shaft (1.0: unscaled).
    pub multipliers: [f32; 3],
    /// Slot 6: control mode (0 position, 1 PWM, 2 current, 3 position and current, 4 deflection,
    /// 5 deflection and current).
    pub control_mode: u8,
    /// Slot 7: resolutions of motor 1, motor 2 and the shaft.
    pub resolutions: [Resolution; 3],
    /// Slot 10: whether the position limits are enforced.
    pub limits_active: bool,
    /// Slot 11: `[inf, sup]` of motors 1 and 2, in the firmware's internal sign (not negated like
    /// inputs and measurements) shifted to wire ticks. In wire terms motor `i` accepts
    /// `[-sup_i, -inf_i]` (`cmd_set_inputs` clamps after negating).
    pub limits_internal: [[i32; 2]; 2],
}

/// Parses GET_PARAM_LIST's payload (`CMD` first, the wrong-`LEN` header already stripped),
/// checking its length against its parameter count and its (partial) checksum.
pub fn parse_params(payload: &[u8]) -> Result<DeviceParams, ReplyError> {
    let bad = |s: String| ReplyError::BadParams(s);
    if payload.len() < 2 || payload[0] != GET_PARAM_LIST {
        return Err(bad(format!("does not start with CMD 0x{GET_PARAM_LIST:02X}")));
    }
    let count = payload[1];
    let len = param_list_len(count).ok_or_else(|| bad(format!("{count} parameters (13 or 14 expected)")))?;
    // `get_param_list` clears the UART's transmit FIFO right after `commWrite` returns, which is
    // as soon as one byte has left: the packet's last few bytes (its checksum among them) are
    // probably never sent. So the packet may end early, but not before the slots read here.
    if payload.len() > len || payload.len() < PARAMS_NEEDED {
        return Err(bad(format!("{} bytes: {PARAMS_NEEDED}..={len} expected for {count} parameters", payload.len())));
    }
    if payload.len() == len {
        let span = param_list_checksum_span(len);
        if crate::frame::checksum(&payload[..span]) != payload[len - 1] {
            return Err(bad("checksum mismatch".into()));
        }
    }
    let slot = |k: usize, ty: u8, n: u8| -> Result<&[u8], ReplyError> {
        let base = 2 + PARAM_SLOT * (k - 1);
        if payload[base] != ty || payload[base + 1] != n {
            return Err(bad(format!(
                "slot {k} has type {} x {}, expected {ty} x {n}",
                payload[base],
                payload[base + 1]
            )));
        }
        Ok(&payload[base + 2..base + PARAM_SLOT])
    };
    let id = slot(1, TYPE_UINT8, 1)?[0];
    let input_mode = slot(5, TYPE_FLAG, 1)?[0];
    let control_mode = slot(6, TYPE_FLAG, 1)?[0];
    let m = slot(9, TYPE_FLOAT, 3)?;
    let multipliers = [0, 1, 2].map(|i| f32::from_be_bytes([m[4 * i], m[4 * i + 1], m[4 * i + 2], m[4 * i + 3]]));
    let r = slot(7, TYPE_UINT8, 3)?;
    let mut resolutions = [Resolution::default(); 3];
    for (i, res) in resolutions.iter_mut().enumerate() {
        *res = Resolution::new(r[i]).ok_or_else(|| bad(format!("resolution {} of sensor {}", r[i], i + 1)))?;
    }
    let limits_active = slot(10, TYPE_FLAG, 1)?[0] != 0;
    let l = slot(11, TYPE_INT32, 4)?;
    let v = |i: usize| i32::from_be_bytes([l[4 * i], l[4 * i + 1], l[4 * i + 2], l[4 * i + 3]]);
    let limits_internal = [[v(0), v(1)], [v(2), v(3)]];
    Ok(DeviceParams { count, id, input_mode, control_mode, multipliers, resolutions, limits_active, limits_internal })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn watchdog_settings_follow_the_firmware() {
        assert_eq!(watchdog_setting(0.0), 0);
        assert_eq!(watchdog_setting(1.0), 50);
        assert_eq!(watchdog_setting(100.0), 250);
        assert_eq!(watchdog_setting(0.001), 3);
        // v = 250: 122 counts at 24.414 Hz.
        assert!((watchdog_timeout_s(250) - 122.0 / 24.414).abs() < 1e-9);
        assert!((watchdog_timeout_s(50) - 0.983).abs() < 0.01);
    }

    #[test]
    fn info_without_max_stiffness_is_refused() {
        let text = "\r\nFirmware version: QBADV v6.1.2.\r\n\r\nDEVICE INFO\r\nID: 3\r\nMotor enabled: NO\r\n";
        assert_eq!(parse_info(text), Err(ReplyError::MissingInfo("Max stiffness:")));
        let text = format!("{text}Max stiffness: 2870\r\n");
        let info = parse_info(&text).unwrap();
        assert_eq!(info.max_stiffness_ticks, 2870);
        assert_eq!(info.firmware, "QBADV v6.1.2");
        assert_eq!(info.id, 3);
        assert!(!info.motors_enabled);
    }
}
