//! Pliant's wire contract (see `docs/PROTOCOL.md`): every zenoh key expression ([`keys`]) and
//! every payload ([`payload`]), with exactly one [`encode`] and one [`decode`].
//!
//! Payloads are JSON objects (zenoh encoding `application/json`) carrying `"v"` (the schema
//! version, [`SCHEMA_VERSION`]) and `"kind"` next to their fields. Decoding is strict: unknown or
//! missing fields, a wrong kind, another schema version, trailing bytes, integers beyond
//! 2^53 - 1 and arrays of the wrong length are rejected with an error that says what and, for
//! versions, which side is older. Numbers are SI units as the field names say; arrays are plain
//! `f64` lists.
//!
//! Version 1 payloads (an older sender) are still decoded ([`decode_versioned`] says so): they
//! lack `case` and `phase` (taken as `""` and `"learning"`, `"free_run"` for trial 0) and carry
//! checksums and episodes as numbers (taken as they are).

pub mod keys;
pub mod payload;

pub use keys::{KeyError, Keys};
pub use payload::*;

use serde::de::DeserializeOwned;
use serde::Serialize;

/// The version of every payload schema in this crate.
pub const SCHEMA_VERSION: u32 = 2;

/// The oldest version still decoded (upgraded on the way in).
pub const OLDEST_DECODED_VERSION: u32 = 1;

/// The largest integer on the wire, 2^53 - 1 (exact in every JSON reader).
pub const MAX_WIRE_INTEGER: u64 = (1 << 53) - 1;

/// A payload type: its `"kind"` tag and its own consistency check.
pub trait Message: Serialize + DeserializeOwned {
    const KIND: &'static str;
    /// Checks array lengths and other invariants after parsing.
    fn check(&self) -> Result<(), String> {
        Ok(())
    }
}

/// Why a payload was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("not a JSON object: {0}")]
    Syntax(String),
    #[error("missing or non-integer `v` (schema version)")]
    NoVersion,
    #[error("schema version {got} but this build speaks {oldest} to {expected}: the {older} side is older")]
    Version { got: u64, oldest: u32, expected: u32, older: &'static str },
    #[error("integer {0} is beyond 2^53 - 1 (64-bit values travel as strings)")]
    Integer(String),
    #[error("kind `{got}` where `{expected}` was expected")]
    Kind { got: String, expected: &'static str },
    #[error("bad `{kind}` payload: {message}")]
    Fields { kind: &'static str, message: String },
}

/// Encodes a payload: its fields plus `"v"` and `"kind"`.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    let mut value = serde_json::to_value(message).unwrap_or(serde_json::Value::Null);
    if let Some(obj) = value.as_object_mut() {
        obj.insert("v".into(), SCHEMA_VERSION.into());
        obj.insert("kind".into(), M::KIND.into());
    }
    serde_json::to_vec(&value).unwrap_or_default()
}

/// Decodes a payload of type `M` strictly (see the crate docs); version 1 payloads included.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    decode_versioned(bytes).map(|(m, _)| m)
}

/// Decodes a payload of type `M` strictly; also returns the version it was sent in (below
/// [`SCHEMA_VERSION`]: an older sender, upgraded on the way in).
pub fn decode_versioned<M: Message>(bytes: &[u8]) -> Result<(M, u32), DecodeError> {
    let StrictValue(mut value) = serde_json::from_slice(bytes).map_err(|e| DecodeError::Syntax(e.to_string()))?;
    let obj = value.as_object_mut().ok_or_else(|| DecodeError::Syntax("not an object".into()))?;
    let v = obj.remove("v").and_then(|v| v.as_u64()).ok_or(DecodeError::NoVersion)?;
    // (Version 1 sent 64-bit checksums and episodes as numbers; they are upgraded below.)
    if v >= 2 {
        check_integer_literals(bytes)?;
    }
    if v < u64::from(OLDEST_DECODED_VERSION) || v > u64::from(SCHEMA_VERSION) {
        let older = if v < u64::from(SCHEMA_VERSION) { "sending" } else { "receiving" };
        return Err(DecodeError::Version { got: v, oldest: OLDEST_DECODED_VERSION, expected: SCHEMA_VERSION, older });
    }
    match obj.remove("kind") {
        Some(serde_json::Value::String(k)) if k == M::KIND => {}
        Some(other) => {
            return Err(DecodeError::Kind { got: other.as_str().unwrap_or("?").to_string(), expected: M::KIND })
        }
        None => return Err(DecodeError::Kind { got: String::new(), expected: M::KIND }),
    }
    if v == 1 {
        upgrade_v1(M::KIND, obj);
    }
    check_integers(&value)?;
    let message: M =
        serde_json::from_value(value).map_err(|e| DecodeError::Fields { kind: M::KIND, message: e.to_string() })?;
    message.check().map_err(|message| DecodeError::Fields { kind: M::KIND, message })?;
    Ok((message, v as u32))
}

/// Rejects an integer literal (digits without a fraction or exponent) beyond ±(2^53 - 1) in the
/// raw text, strings aside: parsed, one of 2^64 or more would become a float and slip past
/// [`check_integers`].
fn check_integer_literals(bytes: &[u8]) -> Result<(), DecodeError> {
    let (mut i, mut in_string) = (0, false);
    while i < bytes.len() {
        let b = bytes[i];
        if in_string {
            match b {
                b'\\' => i += 1,
                b'"' => in_string = false,
                _ => {}
            }
            i += 1;
            continue;
        }
        if b == b'"' {
            in_string = true;
            i += 1;
            continue;
        }
        if b == b'-' || b.is_ascii_digit() {
            let start = i;
            while i < bytes.len() && matches!(bytes[i], b'-' | b'+' | b'.' | b'e' | b'E' | b'0'..=b'9') {
                i += 1;
            }
            let token = &bytes[start..i];
            if !token.iter().any(|c| matches!(c, b'.' | b'e' | b'E')) {
                let digits = token.strip_prefix(b"-").unwrap_or(token);
                let big = digits.len() > 16
                    || std::str::from_utf8(digits)
                        .ok()
                        .and_then(|d| d.parse::<u64>().ok())
                        .is_some_and(|v| v > MAX_WIRE_INTEGER);
                if big {
                    return Err(DecodeError::Integer(String::from_utf8_lossy(token).into_owned()));
                }
            }
            continue;
        }
        i += 1;
    }
    Ok(())
}

/// A JSON value parsed with every object's keys unique: a key given twice is an error (plain
/// parsing keeps the last, so two readers could see two messages).
struct StrictValue(serde_json::Value);

impl<'de> serde::Deserialize<'de> for StrictValue {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(StrictVisitor).map(StrictValue)
    }
}

struct StrictVisitor;

impl<'de> serde::de::Visitor<'de> for StrictVisitor {
    type Value = serde_json::Value;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E>(self, v: bool) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_i64<E>(self, v: i64) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_u64<E>(self, v: u64) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Self::Value, E> {
        serde_json::Number::from_f64(v)
            .map(serde_json::Value::Number)
            .ok_or_else(|| E::custom("a number that is not finite"))
    }
    fn visit_str<E>(self, v: &str) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_string<E>(self, v: String) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_unit<E>(self) -> Result<Self::Value, E> {
        Ok(serde_json::Value::Null)
    }
    fn visit_none<E>(self) -> Result<Self::Value, E> {
        Ok(serde_json::Value::Null)
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(1 << 16));
        while let Some(StrictValue(v)) = seq.next_element()? {
            out.push(v);
        }
        Ok(serde_json::Value::Array(out))
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let mut out = serde_json::Map::new();
        while let Some(key) = map.next_key::<String>()? {
            let StrictValue(v) = map.next_value()?;
            if out.insert(key.clone(), v).is_some() {
                return Err(serde::de::Error::custom(format!("the key `{key}` is given twice")));
            }
        }
        Ok(serde_json::Value::Object(out))
    }
}

/// Rejects integers beyond ±(2^53 - 1) anywhere in `value`.
fn check_integers(value: &serde_json::Value) -> Result<(), DecodeError> {
    match value {
        serde_json::Value::Number(n) => {
            let big = n.as_u64().is_some_and(|u| u > MAX_WIRE_INTEGER)
                || n.as_i64().is_some_and(|i| i.unsigned_abs() > MAX_WIRE_INTEGER);
            if big {
                return Err(DecodeError::Integer(n.to_string()));
            }
            Ok(())
        }
        serde_json::Value::Array(a) => a.iter().try_for_each(check_integers),
        serde_json::Value::Object(o) => o.values().try_for_each(check_integers),
        _ => Ok(()),
    }
}

/// A version 1 payload made version 2 (see the crate docs).
fn upgrade_v1(kind: &str, obj: &mut serde_json::Map<String, serde_json::Value>) {
    use serde_json::Value;
    fn trial_fields(obj: &mut serde_json::Map<String, Value>) {
        if obj.contains_key("trial") && !obj.contains_key("case") {
            let free = obj.get("trial").and_then(Value::as_u64) == Some(0);
            obj.insert("case".into(), Value::String(String::new()));
            obj.insert("phase".into(), Value::String(if free { "free_run" } else { "learning" }.into()));
        }
        for key in ["episode", "checksum", "table_checksum"] {
            if let Some(n @ Value::Number(_)) = obj.get(key) {
                let text = n.to_string();
                obj.insert(key.into(), Value::String(text));
            }
        }
    }
    match kind {
        "trial" | "ff" | "ff_ack" | "state" | "log" | "plant_log" => trial_fields(obj),
        "state_batch" => {
            if let Some(Value::Array(states)) = obj.get_mut("states") {
                for s in states.iter_mut().filter_map(Value::as_object_mut) {
                    trial_fields(s);
                }
            }
        }
        "status" if !obj.contains_key("run") => {
            obj.insert("run".into(), Value::String("learning".into()));
        }
        _ => {}
    }
}

/// FNV-1a's (64 bit) starting state.
pub const FNV1A64_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// FNV-1a (64 bit) state `h` after `bytes`: the one hash of the project (table and log
/// checksums, stored trials, fingerprints), stable across builds and platforms.
pub fn fnv1a64_update(h: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(h, |h, b| (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// FNV-1a (64 bit) of `bytes`.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    fnv1a64_update(FNV1A64_OFFSET, bytes)
}

/// FNV-1a (64 bit) over the little-endian bytes of every `f64` of `arrays`, in order: the
/// checksum of tables and logs (easy to recompute in any language).
pub fn checksum(arrays: &[&[f64]]) -> u64 {
    arrays.iter().flat_map(|a| a.iter()).fold(FNV1A64_OFFSET, |h, v| fnv1a64_update(h, &v.to_le_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Trial `trial` of case `c`'s learning, `len` ticks of 1 ms, one joint.
    fn start(trial: u64, len: u64) -> TrialStart {
        TrialStart {
            trial,
            case: "c".into(),
            phase: Phase::Learning,
            len,
            dt_s: 1e-3,
            q0_rad: vec![0.0],
            episode: 1,
            attempt: 0,
        }
    }

    /// Trial 4's table of 3 samples.
    fn table_4() -> Table {
        Table::new(&start(4, 3), vec![0.1; 3], vec![1.0; 3], vec![0.1; 3], vec![0.0; 3], vec![0.0; 3], vec![0.0; 3])
    }

    fn motor() -> Motor {
        Motor { trial: 3, seq: 17, r_rad: 0.25, d_rad: 0.1 }
    }

    #[test]
    fn golden_bytes() {
        // Keys are sorted (serde_json's map), so the bytes are stable.
        assert_eq!(
            String::from_utf8(encode(&motor())).unwrap(),
            r#"{"d_rad":0.1,"kind":"motor","r_rad":0.25,"seq":17,"trial":3,"v":2}"#
        );
        let back: Motor = decode(br#"{"v":2,"kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1}"#).unwrap();
        assert_eq!(back, motor());
    }

    /// A learner status without a warm start keeps its bytes (the field is absent); with one it
    /// round-trips, and a weight outside [0, 1] or a negative figure is rejected.
    #[test]
    fn a_status_carries_its_warm_start_and_checks_it() {
        let plain = LearnerStatus {
            case: "R=3".into(),
            trial: 2,
            e_rad: vec![Some(0.02), None],
            state: LearnerState::Learning,
            run: LearnerState::Learning,
            refused: 0,
            warm_start: None,
        };
        assert_eq!(
            String::from_utf8(encode(&plain)).unwrap(),
            r#"{"case":"R=3","e_rad":[0.02,null],"kind":"status","run":"learning","state":"learning","trial":2,"v":2}"#
        );
        let warm = LearnerStatus {
            warm_start: Some(WarmStartStatus { extrapolation: Some(14.9), weight: 0.53, restarted_cold: vec![1] }),
            ..plain
        };
        let bytes = encode(&warm);
        assert_eq!(decode::<LearnerStatus>(&bytes).unwrap(), warm);
        let text = String::from_utf8(bytes).unwrap();
        assert!(text.contains(r#""warm_start":{"extrapolation":14.9,"restarted_cold":[1],"weight":0.53}"#), "{text}");
        for (from, to, why) in [
            (r#""weight":0.53"#, r#""weight":1.5"#, "weight"),
            (r#""extrapolation":14.9"#, r#""extrapolation":-1.0"#, "extrapolation"),
        ] {
            let broken = text.replace(from, to);
            let err = decode::<LearnerStatus>(broken.as_bytes()).unwrap_err().to_string();
            assert!(err.contains(why), "{broken}: {err}");
        }
    }

    #[test]
    fn rejects_malformed_payloads() {
        let cases: [(&[u8], &str); 16] = [
            (b"not json", "not a JSON object"),
            (br#"[1,2]"#, "not an object"),
            (br#"{"kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1}"#, "schema version"),
            (br#"{"v":3,"kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1}"#, "receiving side is older"),
            (br#"{"v":0,"kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1}"#, "sending side is older"),
            (br#"{"v":2,"kind":"sensor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1}"#, "kind `sensor`"),
            (br#"{"v":2,"kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1,"x":1}"#, "unknown field"),
            (br#"{"v":2,"kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1} trailing"#, "trailing"),
            (br#"{"v":2,"kind":"motor","trial":9007199254740992,"seq":17,"r_rad":0.25,"d_rad":0.1}"#, "beyond 2^53"),
            (br#"{"v":2,"kind":"motor","trial":3,"seq":-9007199254740992,"r_rad":0.25,"d_rad":0.1}"#, "beyond 2^53"),
            // Issue 31: 2^64 and beyond (a float once parsed), even in a float field; 1e30 where
            // an integer is due; a key given twice (plain parsing keeps the last).
            (
                br#"{"v":2,"kind":"motor","trial":18446744073709551616,"seq":17,"r_rad":0.25,"d_rad":0.1}"#,
                "beyond 2^53",
            ),
            (
                br#"{"v":2,"kind":"motor","trial":3,"seq":17,"r_rad":100000000000000000000000,"d_rad":0.1}"#,
                "beyond 2^53",
            ),
            (
                br#"{"v":2,"kind":"motor","trial":1e30,"seq":17,"r_rad":0.25,"d_rad":0.1}"#,
                "invalid type: floating point",
            ),
            (
                br#"{"v":2,"kind":"motor","trial":3.0,"seq":17,"r_rad":0.25,"d_rad":0.1}"#,
                "invalid type: floating point",
            ),
            (
                br#"{"v":2,"kind":"motor","trial":3,"trial":4,"seq":17,"r_rad":0.25,"d_rad":0.1}"#,
                "`trial` is given twice",
            ),
            (
                br#"{"v":2,"kind":"motor","kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1}"#,
                "`kind` is given twice",
            ),
        ];
        for (bytes, expected) in cases {
            let err = decode::<Motor>(bytes).unwrap_err().to_string();
            assert!(err.contains(expected), "{}: {err}", String::from_utf8_lossy(bytes));
        }
        // Digits inside strings are not numbers; an exponent makes a float (allowed where one is due).
        let named: Motor = decode(br#"{"v":2,"kind":"motor","trial":3,"seq":17,"r_rad":2.5e-1,"d_rad":0.1}"#).unwrap();
        assert_eq!(named, motor());
        assert!(check_integer_literals(br#"{"case":"99999999999999999999","x":"\"123456789012345678"}"#).is_ok());
        let err = decode::<Motor>(br#"{"v":2,"kind":"motor","trial":3,"seq":17,"r_rad":0.25}"#).unwrap_err();
        assert!(err.to_string().contains("missing field `d_rad`"), "{err}");
    }

    #[test]
    fn nullable_fields_must_be_present() {
        let log = PlantLog {
            trial: 1,
            case: "c".into(),
            phase: Phase::Learning,
            len: 1,
            q_true_rad: vec![vec![0.0]],
            r_applied_rad: vec![vec![0.0]],
            contact_force_n: vec![],
            clamped_ticks: 0,
            late_commands: 0,
            deadline_misses: 0,
            tick_lateness_us: [0.0; 3],
            tick_period_us: [0.0; 3],
            blowup: None,
            stale_readings: Vec::new(),
            attempt: 0,
        };
        let text = String::from_utf8(encode(&log)).unwrap();
        assert!(text.contains(r#""blowup":null"#), "{text}");
        assert_eq!(decode::<PlantLog>(text.as_bytes()).unwrap(), log);
        let missing = text.replace(r#""blowup":null,"#, "");
        let err = decode::<PlantLog>(missing.as_bytes()).unwrap_err().to_string();
        assert!(err.contains("missing field `blowup`"), "{err}");
        let err = decode::<RecordControl>(br#"{"v":2,"kind":"record_control","action":"start"}"#).unwrap_err();
        assert!(err.to_string().contains("missing field `segment`"), "{err}");
        let err = decode::<ModeRequest>(br#"{"v":2,"kind":"mode_request","mode":"teach","ramp_s":1}"#).unwrap_err();
        assert!(err.to_string().contains("missing field `d_rad`"), "{err}");
        let err = decode::<ModeReply>(br#"{"v":2,"kind":"mode_reply","joint":0,"mode":"teach","accepted":true}"#)
            .unwrap_err();
        assert!(err.to_string().contains("missing field `reason`"), "{err}");
    }

    #[test]
    fn table_lengths_and_checksum_are_checked() {
        let mut t = table_4();
        assert!(decode::<Table>(&encode(&t)).is_ok());
        t.kp_on.pop();
        let err = decode::<Table>(&encode(&t)).unwrap_err().to_string();
        assert!(err.contains("kp_on has 2 values, len is 3"), "{err}");
        let mut t = table_4();
        t.r_ff_rad[1] = 0.2;
        let err = decode::<Table>(&encode(&t)).unwrap_err().to_string();
        assert!(err.contains("checksum"), "{err}");
    }

    #[test]
    fn trial_announcements_are_checked_against_the_node() {
        let ok = TrialStart { q0_rad: vec![0.1, 0.2], ..start(1, 2000) };
        assert!(ok.check_for(2, 1e-3).is_ok());
        let cases = [
            (TrialStart { len: 1_000_000_000_000, ..ok.clone() }, "len = 1000000000000"),
            (TrialStart { len: 0, ..ok.clone() }, "outside 1 to 3600000"),
            (TrialStart { dt_s: -1.0, ..ok.clone() }, "this node's period is 0.001"),
            (TrialStart { dt_s: f64::INFINITY, ..ok.clone() }, "dt_s = inf"),
            (TrialStart { q0_rad: vec![0.0, f64::NAN], ..ok.clone() }, "not finite"),
            (TrialStart { q0_rad: vec![0.0], ..ok.clone() }, "1 start angles for a 2-joint robot"),
        ];
        for (start, expected) in cases {
            let err = start.check_for(2, 1e-3).unwrap_err();
            assert!(err.contains(expected), "{err}");
        }
    }

    #[test]
    fn sixty_four_bit_values_travel_as_strings() {
        let t = table_4();
        assert!(t.checksum > MAX_WIRE_INTEGER, "pick data whose checksum is large");
        let text = String::from_utf8(encode(&t)).unwrap();
        assert!(text.contains(&format!(r#""checksum":"{}""#, t.checksum)), "{text}");
        assert_eq!(decode::<Table>(text.as_bytes()).unwrap(), t);
        let st = TrialStart { episode: u64::MAX, ..start(1, 10) };
        let text = String::from_utf8(encode(&st)).unwrap();
        assert!(text.contains(r#""episode":"18446744073709551615""#), "{text}");
        for bad in [r#""episode":"-1""#, r#""episode":"1e3""#, r#""episode":"""#, r#""episode":7"#] {
            let forged = text.replace(r#""episode":"18446744073709551615""#, bad);
            assert!(decode::<TrialStart>(forged.as_bytes()).is_err(), "{bad}");
        }
    }

    #[test]
    fn version_1_payloads_are_decoded_as_from_an_older_sender() {
        let v1 =
            br#"{"v":1,"kind":"trial","trial":2,"len":10,"dt_s":0.001,"q0_rad":[0.0],"episode":12345678901234567890}"#;
        let (st, v) = decode_versioned::<TrialStart>(v1).unwrap();
        assert_eq!(v, 1);
        assert_eq!((st.case.as_str(), st.phase, st.episode), ("", Phase::Learning, 12345678901234567890));
        let v1 = br#"{"v":1,"kind":"state_batch","states":[{"trial":0,"seq":3,"t_s":0.0,"q_rad":0.0,"qd_rad_per_s":0.0,"r_rad":0.0,"d_rad":0.0,"e_rad":0.0,"e_rate_rad_per_s":0.0}]}"#;
        let (b, _) = decode_versioned::<StateBatch>(v1).unwrap();
        assert_eq!(b.states[0].phase, Phase::FreeRun);
        let (m, v) =
            decode_versioned::<Motor>(br#"{"v":2,"kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1}"#)
                .unwrap();
        assert_eq!((m, v), (motor(), 2));
        let err =
            decode::<Motor>(br#"{"v":0,"kind":"motor","trial":3,"seq":17,"r_rad":0.25,"d_rad":0.1}"#).unwrap_err();
        assert!(err.to_string().contains("speaks 1 to 2: the sending side is older"), "{err}");
    }

    #[test]
    fn tables_are_bound_to_their_trial_and_the_agents_period() {
        let t = table_4();
        assert!(t.is_for(&start(4, 3)) && t.check_for(1e-3).is_ok());
        assert!(!t.is_for(&start(5, 3)), "another trial");
        assert!(!t.is_for(&start(4, 4)), "another length");
        assert!(!t.is_for(&TrialStart { case: "d".into(), ..start(4, 3) }), "another case");
        assert!(!t.is_for(&TrialStart { phase: Phase::Identification, ..start(4, 3) }), "another phase");
        assert!(t.check_for(2e-3).unwrap_err().contains("this node's period is 0.002"));
    }

    #[test]
    fn checksum_is_fnv1a_over_le_bytes() {
        // FNV-1a of the 8 bytes of 0.0 (all zero).
        let mut h: u64 = 0xcbf29ce484222325;
        for _ in 0..8 {
            h = h.wrapping_mul(0x100000001b3);
        }
        assert_eq!(checksum(&[&[0.0]]), h);
        assert_ne!(checksum(&[&[1.0, 2.0]]), checksum(&[&[2.0, 1.0]]));
    }

    proptest! {
        #[test]
        fn floats_round_trip_exactly(q in proptest::num::f64::NORMAL, seq in 0u64..1_000_000, t in 0.0f64..1e4) {
            let s = Sensor { trial: 1, seq, t_s: t, q_rad: q, stale: false };
            let back: Sensor = decode(&encode(&s)).unwrap();
            prop_assert_eq!(back.q_rad.to_bits(), q.to_bits());
            prop_assert_eq!(back.t_s.to_bits(), t.to_bits());
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode::<Table>(&bytes);
            let _ = decode::<Sensor>(&bytes);
        }
    }
}
