//! Every key expression Pliant uses, built in one place. `<fleet>` and `<robot>` are single key
//! chunks (no `/`, no wildcards); joints are numbered from 0. QoS: reliable everywhere; per-tick
//! messages (`sensor`, `motor`, `state`) use blocking congestion control (none may be lost: takes
//! are recorded from the states).
//!
//! | key | publisher -> subscribers | payload | rate |
//! |---|---|---|---|
//! | `pliant/<fleet>/<robot>/trial` | learner -> plant, agents | [`crate::TrialStart`] | per trial |
//! | `pliant/<fleet>/<robot>/joint/<i>/ff` | learner -> agent i | [`crate::Table`] | per trial |
//! | `pliant/<fleet>/<robot>/joint/<i>/ack` | agent i -> learner | [`crate::TableAck`] | per trial |
//! | `pliant/<fleet>/<robot>/joint/<i>/sensor` | plant -> agent i | [`crate::Sensor`] | per tick |
//! | `pliant/<fleet>/<robot>/joint/<i>/motor` | agent i -> plant | [`crate::Motor`] | per tick |
//! | `pliant/<fleet>/<robot>/joint/<i>/state` | agent i -> anyone | [`crate::State`] | per tick |
//! | `pliant/<fleet>/<robot>/joint/<i>/log` | agent i -> learner | [`crate::JointLog`] | per trial |
//! | `pliant/<fleet>/<robot>/plant/log` | plant -> learner | [`crate::PlantLog`] | per trial |
//! | `pliant/<fleet>/<robot>/learner/status` | learner -> anyone | [`crate::LearnerStatus`] | per trial |
//! | `pliant/<fleet>/<robot>/joint/<i>/states` | agent i -> anyone | [`crate::StateBatch`] | every 20 ticks |
//! | `pliant/<fleet>/<robot>/joint/<i>/mode` | queryable of agent i | [`crate::ModeRequest`] -> [`crate::ModeReply`] | on demand |
//! | `pliant/<fleet>/<robot>/record/control` | the robot's operator -> recorders, a simulated hand | [`crate::RecordControl`] | per take |
//! | `pliant/<fleet>/<robot>/record/ack` | recorders -> the control's sender | [`crate::RecordAck`] | per control |
//! | `pliant/<fleet>/<robot>/record/status` | recorders -> anyone | [`crate::RecordStatus`] | every 200 ms |
//! | `pliant/<fleet>/<robot>/estop` | the robot's operator (or learner) -> plant, device agents | any payload | on demand |
//! | `pliant/<fleet>/<robot>/estop/ack/<node>` | plant (`plant`), device agent i (`agent<i>`) -> the stop's sender | [`crate::EstopAck`] | per stop |
//! | `pliant/<fleet>/<robot>/plant/hand` | simulated plant -> anyone | [`crate::HandBatch`] | every 20 free-running ticks |
//! | `pliant/<fleet>/<robot>/{joint/<i>,plant,learner}/alive` | liveliness tokens | - | - |

/// A name that cannot be one key chunk.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{name}` cannot be a key chunk: use letters, digits, '-' or '_' (no '/', '*', '$', '?', '#', spaces)")]
pub struct KeyError {
    pub name: String,
}

fn chunk(name: &str) -> Result<&str, KeyError> {
    if !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        Ok(name)
    } else {
        Err(KeyError { name: name.to_string() })
    }
}

/// The keys of one robot of one fleet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    /// The robot's name (the last segment of [`Keys::robot_prefix`]).
    pub fn robot(&self) -> &str {
        self.prefix.rsplit('/').next().unwrap_or_default()
    }

    pub fn new(fleet: &str, robot: &str) -> Result<Self, KeyError> {
        Ok(Self { prefix: format!("pliant/{}/{}", chunk(fleet)?, chunk(robot)?) })
    }

    /// `pliant/<fleet>/**`: everything of a fleet.
    pub fn fleet_wildcard(fleet: &str) -> Result<String, KeyError> {
        Ok(format!("pliant/{}/**", chunk(fleet)?))
    }

    /// The keys of every robot of a fleet at once (`pliant/<fleet>/*`): for subscriptions such as
    /// `any_robot(f)?.all_acks()`; parse received keys with a robot's own [`Keys`].
    pub fn any_robot(fleet: &str) -> Result<Self, KeyError> {
        Ok(Self { prefix: format!("pliant/{}/*", chunk(fleet)?) })
    }

    pub fn robot_prefix(&self) -> &str {
        &self.prefix
    }
    pub fn trial(&self) -> String {
        format!("{}/trial", self.prefix)
    }
    pub fn ff(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/ff", self.prefix)
    }
    pub fn ack(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/ack", self.prefix)
    }
    pub fn sensor(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/sensor", self.prefix)
    }
    pub fn motor(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/motor", self.prefix)
    }
    pub fn state(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/state", self.prefix)
    }
    pub fn log(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/log", self.prefix)
    }
    /// `.../trial/go`: the learner's go for a trial on agents that drive their own devices.
    pub fn trial_go(&self) -> String {
        format!("{}/trial/go", self.prefix)
    }
    /// `.../joint/<i>/ready`: agent `i`'s device is at the trial's start pose.
    pub fn ready(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/ready", self.prefix)
    }
    /// `.../joint/*/ready`.
    pub fn all_ready(&self) -> String {
        format!("{}/joint/*/ready", self.prefix)
    }
    /// `.../joint/<i>/device_log`: the one-joint `plant_log` of an agent that drives its own device.
    pub fn device_log(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/device_log", self.prefix)
    }
    /// `.../joint/*/device_log`.
    pub fn all_device_logs(&self) -> String {
        format!("{}/joint/*/device_log", self.prefix)
    }
    pub fn joint_alive(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/alive", self.prefix)
    }
    pub fn plant_log(&self) -> String {
        format!("{}/plant/log", self.prefix)
    }
    pub fn plant_alive(&self) -> String {
        format!("{}/plant/alive", self.prefix)
    }
    pub fn learner_status(&self) -> String {
        format!("{}/learner/status", self.prefix)
    }
    pub fn learner_alive(&self) -> String {
        format!("{}/learner/alive", self.prefix)
    }
    /// `.../planner/plan`: the planner's queryable (a Delta robot's demonstration in, its plan out).
    pub fn planner_plan(&self) -> String {
        format!("{}/planner/plan", self.prefix)
    }
    pub fn planner_alive(&self) -> String {
        format!("{}/planner/alive", self.prefix)
    }
    /// `.../joint/<i>/states`: agent `i`'s states in batches.
    pub fn state_batches(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/states", self.prefix)
    }
    /// `.../joint/*/states`.
    pub fn all_state_batches(&self) -> String {
        format!("{}/joint/*/states", self.prefix)
    }
    /// `.../joint/<i>/mode`: agent `i`'s queryable switching it between track, teach and hold.
    pub fn mode(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/mode", self.prefix)
    }
    /// `.../joint/*/mode`: every agent's mode queryable at once.
    pub fn all_modes(&self) -> String {
        format!("{}/joint/*/mode", self.prefix)
    }
    /// `.../estop`: an emergency stop (any payload): the plant node switches every motor of a
    /// device bus off within one tick and stops (a simulated plant only logs it).
    pub fn estop(&self) -> String {
        format!("{}/estop", self.prefix)
    }
    /// `.../estop/ack/<node>`: node `node` (`plant`, `agent<i>`) acknowledges an emergency stop.
    pub fn estop_ack(&self, node: &str) -> String {
        format!("{}/estop/ack/{node}", self.prefix)
    }
    /// `.../estop/ack/*`: every node's acknowledgement.
    pub fn all_estop_acks(&self) -> String {
        format!("{}/estop/ack/*", self.prefix)
    }
    /// `.../record/control`: start, stop and marks of a kinesthetic take.
    pub fn record_control(&self) -> String {
        format!("{}/record/control", self.prefix)
    }
    /// `.../record/ack`: a recorder's acknowledgement of a control it applied.
    pub fn record_ack(&self) -> String {
        format!("{}/record/ack", self.prefix)
    }
    /// `.../record/status`: a running recorder's take and whether it records.
    pub fn record_status(&self) -> String {
        format!("{}/record/status", self.prefix)
    }
    /// `.../plant/hand`: a simulated plant's scripted hand, per free-running tick.
    pub fn plant_hand(&self) -> String {
        format!("{}/plant/hand", self.prefix)
    }
    /// `.../joint/*/ff`: every joint's tables.
    pub fn all_ff(&self) -> String {
        format!("{}/joint/*/ff", self.prefix)
    }
    /// `.../joint/*/sensor`: every joint's readings.
    pub fn all_sensors(&self) -> String {
        format!("{}/joint/*/sensor", self.prefix)
    }
    /// `.../joint/<i>/stats`, `.../plant/stats`, `.../learner/stats`, `.../planner/stats`: a
    /// node's counters ([`crate::NodeStats`]).
    pub fn joint_stats(&self, joint: usize) -> String {
        format!("{}/joint/{joint}/stats", self.prefix)
    }
    pub fn plant_stats(&self) -> String {
        format!("{}/plant/stats", self.prefix)
    }
    pub fn learner_stats(&self) -> String {
        format!("{}/learner/stats", self.prefix)
    }
    pub fn planner_stats(&self) -> String {
        format!("{}/planner/stats", self.prefix)
    }
    /// `.../**/stats`: every node's counters.
    pub fn all_stats(&self) -> String {
        format!("{}/**/stats", self.prefix)
    }
    /// `.../joint/*/motor`: every joint's commands (the plant subscribes once).
    pub fn all_motors(&self) -> String {
        format!("{}/joint/*/motor", self.prefix)
    }
    /// `.../joint/*/log`, `.../joint/*/state`, `.../joint/*/ack`.
    pub fn all_logs(&self) -> String {
        format!("{}/joint/*/log", self.prefix)
    }
    pub fn all_states(&self) -> String {
        format!("{}/joint/*/state", self.prefix)
    }
    pub fn all_acks(&self) -> String {
        format!("{}/joint/*/ack", self.prefix)
    }

    /// `(robot, rest)` of a key `pliant/<fleet>/<robot>/<rest>` of any fleet, e.g.
    /// `("arm-1", "joint/2/alive")`.
    pub fn split_robot(key: &str) -> Option<(&str, &str)> {
        let mut parts = key.strip_prefix("pliant/")?.splitn(3, '/');
        let (_fleet, robot, rest) = (parts.next()?, parts.next()?, parts.next()?);
        Some((robot, rest))
    }

    /// The joint index in a `.../joint/<i>/...` key of this robot.
    pub fn joint_of(&self, key: &str) -> Option<usize> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/joint/")?;
        rest.split('/').next()?.parse().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_and_parses_keys() {
        let k = Keys::new("lab", "arm-1").unwrap();
        assert_eq!(k.motor(2), "pliant/lab/arm-1/joint/2/motor");
        assert_eq!(k.joint_of("pliant/lab/arm-1/joint/2/motor"), Some(2));
        assert_eq!(k.joint_of("pliant/lab/arm-2/joint/2/motor"), None);
        assert_eq!(Keys::split_robot("pliant/lab/arm-1/joint/2/alive"), Some(("arm-1", "joint/2/alive")));
        assert_eq!(Keys::split_robot("other/lab/arm-1/x"), None);
        assert_eq!(Keys::fleet_wildcard("lab").unwrap(), "pliant/lab/**");
        assert_eq!(Keys::any_robot("lab").unwrap().all_acks(), "pliant/lab/*/joint/*/ack");
    }

    #[test]
    fn rejects_names_that_are_not_one_chunk() {
        for bad in ["", "a/b", "a*", "$x", "a b", "x?"] {
            assert!(Keys::new("lab", bad).is_err(), "{bad}");
            assert!(Keys::new(bad, "r").is_err(), "{bad}");
        }
    }
}
