//! Where a bus of qbmoves is, as one line:
//! `qbmove:PORT,ids=1,2,3[,baud=2000000][,watchdog_s=0.5][,max_speed_rad_per_s=100][,activate_within_rad=0.5]`
//! (the form of `pliant plant --actuator` and of a fleet file's `actuator`). Joint `i` of the
//! robot is the `i`-th id; the optional settings are [`BusOptions`]' `watchdog_s`,
//! `max_motor_speed_rad_per_s` and `activate_within_rad`.

use crate::bus::{BusError, BusOptions, QbmoveBus};
use crate::port::SerialPort;
use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

/// A qbmove bus (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct QbmoveSpec {
    pub port: PathBuf,
    pub ids: Vec<u8>,
    pub baud: u32,
    pub watchdog_s: f64,
    pub max_speed_rad_per_s: Option<f64>,
    pub activate_within_rad: Option<f64>,
}

/// Why a spec was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{spec}`: {why} (expected qbmove:PORT,ids=1,2,3[,baud=2000000|460800][,watchdog_s=S])")]
pub struct SpecError {
    pub spec: String,
    pub why: String,
}

impl FromStr for QbmoveSpec {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        let err = |why: String| SpecError { spec: s.to_string(), why };
        let rest = s.strip_prefix("qbmove:").ok_or_else(|| err("does not start with `qbmove:`".into()))?;
        let mut parts = rest.split(',');
        let port = parts.next().filter(|p| !p.is_empty()).ok_or_else(|| err("no port".into()))?;
        let mut spec = QbmoveSpec {
            port: PathBuf::from(port),
            ids: Vec::new(),
            baud: 2_000_000,
            watchdog_s: 0.5,
            max_speed_rad_per_s: None,
            activate_within_rad: None,
        };
        let mut key = "";
        for part in parts {
            let value = match part.split_once('=') {
                Some((k, v)) => {
                    key = match k {
                        "ids" | "id" | "baud" | "watchdog_s" | "max_speed_rad_per_s" | "activate_within_rad" => k,
                        other => return Err(err(format!("unknown setting `{other}`"))),
                    };
                    v
                }
                None if key == "ids" || key == "id" => part,
                None => return Err(err(format!("`{part}` is not KEY=VALUE"))),
            };
            match key {
                "ids" | "id" => {
                    let id: u8 = value.parse().map_err(|_| err(format!("id `{value}` is not 1..=255")))?;
                    if id == 0 {
                        return Err(err("id 0 is the broadcast id".into()));
                    }
                    if spec.ids.contains(&id) {
                        return Err(err(format!("id {id} is listed twice")));
                    }
                    spec.ids.push(id);
                }
                "baud" => {
                    spec.baud = value.parse().map_err(|_| err(format!("baud `{value}`")))?;
                    if crate::port::baud_rate(spec.baud).is_none() {
                        return Err(err(format!("baud {}: a qbmove speaks 2000000 or 460800", spec.baud)));
                    }
                }
                "max_speed_rad_per_s" | "activate_within_rad" => {
                    let v = value
                        .parse::<f64>()
                        .ok()
                        .filter(|v| *v > 0.0 && v.is_finite())
                        .ok_or_else(|| err(format!("{key} `{value}` is not a positive number")))?;
                    if key == "max_speed_rad_per_s" {
                        spec.max_speed_rad_per_s = Some(v);
                    } else {
                        spec.activate_within_rad = Some(v);
                    }
                }
                _ => {
                    spec.watchdog_s = value
                        .parse()
                        .ok()
                        .filter(|v: &f64| (0.0..=5.0).contains(v))
                        .ok_or_else(|| err(format!("watchdog_s `{value}` is not 0..=5")))?;
                }
            }
        }
        if spec.ids.is_empty() {
            return Err(err("no ids".into()));
        }
        Ok(spec)
    }
}

impl fmt::Display for QbmoveSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ids: Vec<String> = self.ids.iter().map(u8::to_string).collect();
        write!(
            f,
            "qbmove:{},ids={},baud={},watchdog_s={}",
            self.port.display(),
            ids.join(","),
            self.baud,
            self.watchdog_s
        )?;
        if let Some(v) = self.max_speed_rad_per_s {
            write!(f, ",max_speed_rad_per_s={v}")?;
        }
        if let Some(v) = self.activate_within_rad {
            write!(f, ",activate_within_rad={v}")?;
        }
        Ok(())
    }
}

/// How long a lockstep bus waits for a reply (see [`QbmoveSpec::options`]).
pub const LOCKSTEP_READ_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(250);

impl QbmoveSpec {
    /// The bus options for control period `period_s`; `pace`: real time (see [`BusOptions::pace`]).
    /// In lockstep (`pace` false: an emulated bus, whose time advances with the commands) a
    /// reply is waited for [`LOCKSTEP_READ_TIMEOUT`]: waiting moves nothing there, and on a
    /// loaded machine the emulator may not run for longer than a real bus's few milliseconds,
    /// which would turn a late reply into a stale reading and change the trial.
    pub fn options(&self, period_s: f64, pace: bool) -> BusOptions {
        let mut o = BusOptions::new(self.ids.clone(), period_s);
        o.watchdog_s = self.watchdog_s;
        o.pace = pace;
        if !pace {
            o.read_timeout = LOCKSTEP_READ_TIMEOUT;
        }
        if let Some(v) = self.max_speed_rad_per_s {
            o.max_motor_speed_rad_per_s = v;
        }
        if let Some(v) = self.activate_within_rad {
            o.activate_within_rad = v;
        }
        o
    }

    /// Whether the port is a pseudo-terminal (an emulated bus): `/dev/pts/N`, or a link to one.
    pub fn is_emulated(&self) -> bool {
        std::fs::canonicalize(&self.port).is_ok_and(|p| p.starts_with("/dev/pts"))
    }

    /// Opens the port and starts the bus. A qbmove always boots at 2,000,000 baud (SET_BAUDRATE
    /// is not stored: `cmd_set_baudrate` writes `c_mem` only and `main` never applies it), so for
    /// 460,800 the port is opened at 2,000,000, SET_BAUDRATE 13 is broadcast (no reply), and the
    /// port switches; a bus already at 460,800 from an earlier run answers there all the same.
    /// If the USB adapter's latency timer could not be set to 1 ms, replies may wait up to its
    /// 16 ms default: the read timeout is raised to 20 ms, and a warning says the control rate
    /// cannot be kept.
    pub fn open(&self, period_s: f64, pace: bool) -> Result<QbmoveBus<SerialPort>, BusError> {
        let io =
            |e: std::io::Error| BusError::Io(std::io::Error::new(e.kind(), format!("{}: {e}", self.port.display())));
        let mut port = SerialPort::open(&self.port, 2_000_000).map_err(io)?;
        let mut options = self.options(period_s, pace);
        if let crate::port::LowLatency::Failed(why) = &port.low_latency {
            tracing::warn!(%why, "could not set the USB adapter's latency timer to 1 ms: replies may wait 16 ms, read timeout raised to 20 ms");
            options.read_timeout = options.read_timeout.max(std::time::Duration::from_millis(20));
        }
        if self.baud != 2_000_000 {
            let mut req = Vec::new();
            crate::command::request_into(crate::command::BROADCAST_ID, crate::command::SET_BAUDRATE, &[13], &mut req);
            crate::port::Port::write_all(&mut port, &req).map_err(io)?;
            std::thread::sleep(std::time::Duration::from_millis(5));
            port.set_baud(self.baud).map_err(io)?;
        }
        QbmoveBus::open(port, options)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn specs_parse_and_print() {
        let s: QbmoveSpec =
            "qbmove:/dev/ttyUSB0,ids=1,2,3,baud=460800,max_speed_rad_per_s=12,activate_within_rad=1".parse().unwrap();
        assert_eq!(s.options(0.001, true).max_motor_speed_rad_per_s, 12.0);
        assert_eq!(s.ids, [1, 2, 3]);
        assert_eq!(s.baud, 460_800);
        assert_eq!(s.to_string().parse::<QbmoveSpec>().unwrap(), s);
        let one: QbmoveSpec = "qbmove:/dev/ttyUSB0,id=4".parse().unwrap();
        assert_eq!(one.ids, [4]);
        for bad in [
            "qbmove:/dev/x",
            "qbmove:,ids=1",
            "qbmove:/dev/x,ids=0",
            "qbmove:/dev/x,ids=1,1",
            "qbmove:/dev/x,ids=300",
            "qbmove:/dev/x,ids=1,baud=9600",
            "qbmove:/dev/x,ids=1,speed=3",
            "serial:/dev/x,ids=1",
            "qbmove:/dev/x,ids=1,watchdog_s=9",
            "qbmove:/dev/x,ids=1,max_speed_rad_per_s=-1",
        ] {
            assert!(bad.parse::<QbmoveSpec>().is_err(), "{bad}");
        }
    }
}
