//! The planner on the wire: a [`PlanRequest`] answered by a [`PlanReply`] (`docs/PROTOCOL.md`,
//! the `.../planner/plan` queryable), with no transport here: the fleet's planner node decodes a
//! query, calls [`answer`] and encodes what it returns.

use crate::{plan_demonstration, Demonstration, Plan, PlanSettings, PlanTable, SegmentLabel};
use pliant_model::delta::DeltaGeometry;
use pliant_msgs::{PlanReply, PlanRequest};

/// The request that asks for `demo` to be planned on `geometry` with `settings`.
pub fn request(demo: &Demonstration, geometry: &DeltaGeometry, settings: &PlanSettings) -> PlanRequest {
    PlanRequest {
        t_s: demo.times().to_vec(),
        p_m: demo.positions().to_vec(),
        segment: demo.labels().map(|l| l.iter().map(|s| s.as_str().to_owned()).collect()).unwrap_or_default(),
        geometry: serde_json::to_value(geometry).unwrap_or_default(),
        settings: serde_json::to_value(settings).unwrap_or_default(),
    }
}

/// Why a request got no plan: its text is what the planner replies with (what is wrong and where).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AnswerError {
    /// The request breaks the protocol (a field inside `geometry` or `settings` unknown or of the
    /// wrong type, a bad label, times not increasing): the planner counts it as rejected.
    #[error("{0}")]
    Malformed(String),
    /// A well-formed demonstration that cannot be planned (unreachable, too fast, the solver).
    #[error("{0}")]
    Unplannable(String),
}

/// Plans a request.
pub fn answer(req: &PlanRequest) -> Result<PlanReply, AnswerError> {
    let malformed = AnswerError::Malformed;
    let geometry: DeltaGeometry =
        serde_json::from_value(req.geometry.clone()).map_err(|e| malformed(format!("`geometry`: {e}")))?;
    geometry.validate().map_err(|e| malformed(format!("`geometry`: {e}")))?;
    let settings: PlanSettings =
        serde_json::from_value(req.settings.clone()).map_err(|e| malformed(format!("`settings`: {e}")))?;
    settings.trajectory.validate().map_err(|e| malformed(format!("`settings`: {e}")))?;
    let labels = if req.segment.is_empty() {
        None
    } else {
        let parse = |(k, s): (usize, &String)| match s.as_str() {
            "stiff" => Ok(SegmentLabel::Stiff),
            "soft" => Ok(SegmentLabel::Soft),
            other => Err(malformed(format!("`segment[{k}]` is `{other}`: expected `stiff` or `soft`"))),
        };
        Some(req.segment.iter().enumerate().map(parse).collect::<Result<Vec<_>, _>>()?)
    };
    let demo = Demonstration::new(req.t_s.clone(), req.p_m.clone(), labels).map_err(|e| malformed(e.to_string()))?;
    let plan = plan_demonstration(&demo, &geometry, &settings).map_err(|e| AnswerError::Unplannable(e.to_string()))?;
    Ok(reply(&plan))
}

/// The reply carrying `plan`.
pub fn reply(plan: &Plan) -> PlanReply {
    let t = plan.table();
    PlanReply {
        len: t.t_s.len() as u64,
        t0_s: plan.joints.t0_s,
        dt_s: plan.joints.dt_s,
        q_rad: t.q_rad.to_vec(),
        qd_rad_per_s: t.qd_rad_per_s.to_vec(),
        qdd_rad_per_s2: t.qdd_rad_per_s2.to_vec(),
        d_rad: t.d_rad.to_vec(),
        p_m: t.p_m,
        report: serde_json::to_value(&plan.joints.report).unwrap_or_default(),
    }
}

/// A reply as a plan table (the form a plan file has); `None` unless it has 3 joints.
pub fn table(reply: &PlanReply) -> Option<PlanTable> {
    let three = |v: &[Vec<f64>]| -> Option<[Vec<f64>; 3]> { v.to_vec().try_into().ok() };
    Some(PlanTable {
        t_s: (0..reply.len as usize).map(|j| reply.t0_s + j as f64 * reply.dt_s).collect(),
        q_rad: three(&reply.q_rad)?,
        qd_rad_per_s: three(&reply.qd_rad_per_s)?,
        qdd_rad_per_s2: three(&reply.qdd_rad_per_s2)?,
        d_rad: three(&reply.d_rad)?,
        p_m: reply.p_m.clone(),
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use pliant_msgs::{decode, encode};

    fn demo() -> Demonstration {
        let t: Vec<f64> = (0..=200).map(|k| k as f64 * 0.01).collect();
        let p =
            t.iter().map(|&t| [0.0, -0.03 + 0.03 * (1.0 - (std::f64::consts::PI * t / 2.0).cos()), -0.15]).collect();
        let labels = t.iter().map(|&t| if t < 0.5 { SegmentLabel::Stiff } else { SegmentLabel::Soft }).collect();
        Demonstration::new(t, p, Some(labels)).unwrap()
    }

    #[test]
    fn a_request_over_the_wire_gives_the_local_plan_bit_for_bit() {
        let (g, settings) = (DeltaGeometry::qb_delta(), PlanSettings::default());
        let req: PlanRequest = decode(&encode(&request(&demo(), &g, &settings))).unwrap();
        let reply: PlanReply = decode(&encode(&answer(&req).unwrap())).unwrap();
        let local = plan_demonstration(&demo(), &g, &settings).unwrap().table();
        assert_eq!(table(&reply).unwrap(), local);
    }

    #[test]
    fn bad_requests_say_what_is_wrong() {
        let (g, settings) = (DeltaGeometry::qb_delta(), PlanSettings::default());
        let mut req = request(&demo(), &g, &settings);
        req.segment[3] = "wobbly".into();
        assert!(answer(&req).unwrap_err().to_string().contains("segment[3]"));
        let mut req = request(&demo(), &g, &settings);
        req.geometry["forearm_m"] = serde_json::json!(-1.0);
        assert!(answer(&req).unwrap_err().to_string().contains("forearm_m"));
        let mut req = request(&demo(), &g, &settings);
        req.settings["trajectory"]["knot_spacing_s"] = serde_json::json!(-1.0);
        assert!(matches!(answer(&req).unwrap_err(), AnswerError::Malformed(why) if why.contains("knot_spacing_s")));
        // Requests sized to exhaust the planner are refused before anything is allocated.
        let mut req = request(&demo(), &g, &settings);
        req.settings["trajectory"]["knot_spacing_s"] = serde_json::json!(1e-9);
        assert!(answer(&req).unwrap_err().to_string().contains("spline segments"), "{}", answer(&req).unwrap_err());
        let mut req = request(&demo(), &g, &settings);
        req.settings["trajectory"]["control_period_s"] = serde_json::json!(1e-12);
        assert!(answer(&req).unwrap_err().to_string().contains("plan samples"));
        let mut req = request(&demo(), &g, &settings);
        req.settings["trajectory"]["eval_per_knot"] = serde_json::json!(1_000_000_000u64);
        assert!(answer(&req).unwrap_err().to_string().contains("evaluation points"));
        let mut req = request(&demo(), &g, &settings);
        req.settings["trajectory"]["max_iterations"] = serde_json::json!(1_000_000u64);
        assert!(answer(&req).unwrap_err().to_string().contains("max_iterations"));
        let mut req = request(&demo(), &g, &settings);
        req.t_s.push(1e12);
        req.p_m.push([0.0, 0.0, -0.15]);
        req.segment.push("soft".into());
        assert!(
            answer(&req).unwrap_err().to_string().contains("beyond the planner's bound"),
            "{}",
            answer(&req).unwrap_err()
        );
        let mut req = request(&demo(), &g, &settings);
        req.p_m[10] = [0.0, 0.0, -1.0];
        assert!(answer(&req).unwrap_err().to_string().contains("sample 10"), "{}", answer(&req).unwrap_err());
        // Which of the two: what breaks the protocol is malformed (counted as rejected), a
        // demonstration that cannot be planned is not.
        assert!(matches!(answer(&req).unwrap_err(), AnswerError::Unplannable(_)));
        let mut req = request(&demo(), &g, &settings);
        req.settings["stiffness"]["d_stiff"] = serde_json::json!(0.4);
        assert!(
            matches!(answer(&req).unwrap_err(), AnswerError::Malformed(why) if why.contains("unknown field `d_stiff`"))
        );
    }
}
