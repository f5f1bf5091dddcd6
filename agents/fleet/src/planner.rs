//! The planner service: a queryable on `.../planner/plan` (`docs/PROTOCOL.md`) that plans a Delta
//! robot's demonstration ([`pliant_planner::wire::answer`]: trajectory IK as a clarabel program,
//! the stiffness profile) and replies with the plan, and the learner's side of it,
//! [`request_plan`]. The node announces itself on `.../planner/alive`.
//!
//! A query without a payload, or whose payload is not a valid `plan_request` (to the last field
//! inside `geometry` and `settings`), is counted as rejected and answered with an error reply
//! saying why; a demonstration the planner cannot plan (an unreachable sample, a plan too fast for
//! the velocity limit) is answered the same way and counted as failed.

use crate::bus::Rejects;
use crate::error::{FleetError, Result};
use pliant_msgs::{decode, encode, Keys, PlanReply, PlanRequest};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use zenoh::bytes::Encoding;
use zenoh::Session;

/// What the planner node has done.
#[derive(Debug, Default)]
pub struct PlannerStats {
    /// Queries answered with a plan.
    pub planned: AtomicU64,
    /// Queries answered with an error (the demonstration could not be planned).
    pub failed: AtomicU64,
    /// Queries whose payload was missing or malformed.
    pub rejects: std::sync::Arc<Rejects>,
}

/// Serves plans for `keys`' robot until the session closes.
pub async fn serve(session: &Session, keys: &Keys, stats: &PlannerStats) -> Result<()> {
    let key = keys.planner_plan();
    let queryable = session
        .declare_queryable(key.clone())
        .await
        .map_err(FleetError::zenoh(format!("declaring the planner's queryable on {key}")))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.planner_alive())
        .await
        .map_err(FleetError::zenoh("declaring the planner's liveliness token"))?;
    tracing::info!(%key, "planner serving");
    while let Ok(query) = queryable.recv_async().await {
        let answer = match query.payload().map(|p| decode::<PlanRequest>(&p.to_bytes())) {
            None => Err(("a plan query carries a `plan_request` payload".to_string(), true)),
            Some(Err(e)) => Err((e.to_string(), true)),
            Some(Ok(req)) => {
                // Planning takes up to a second: off the async threads.
                let planned = tokio::task::spawn_blocking(move || pliant_planner::wire::answer(&req)).await;
                match planned {
                    Ok(Ok(reply)) => Ok(reply),
                    Ok(Err(pliant_planner::wire::AnswerError::Malformed(why))) => Err((why, true)),
                    Ok(Err(pliant_planner::wire::AnswerError::Unplannable(why))) => Err((why, false)),
                    Err(join) => Err((format!("the planner failed: {join}"), false)),
                }
            }
        };
        let sent = match answer {
            Ok(reply) => {
                stats.planned.fetch_add(1, Ordering::Relaxed);
                query.reply(&key, encode(&reply)).encoding(Encoding::APPLICATION_JSON).await
            }
            Err((why, malformed)) => {
                if malformed {
                    stats.rejects.add_one();
                    tracing::warn!(%why, total = stats.rejects.count(), "rejected a plan query");
                } else {
                    stats.failed.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(%why, "could not plan a demonstration");
                }
                query.reply_err(why.into_bytes()).encoding(Encoding::TEXT_PLAIN).await
            }
        };
        if let Err(err) = sent {
            tracing::warn!(%err, "could not answer a plan query");
        }
    }
    Ok(())
}

/// Asks the planner of `keys`' robot to plan `request`; waits up to `timeout` for its reply.
pub async fn request_plan(
    session: &Session,
    keys: &Keys,
    request: &PlanRequest,
    timeout: Duration,
) -> Result<PlanReply> {
    let key = keys.planner_plan();
    let replies = session
        .get(key.clone())
        .payload(encode(request))
        .encoding(Encoding::APPLICATION_JSON)
        .timeout(timeout)
        .await
        .map_err(FleetError::zenoh(format!("querying the planner on {key}")))?;
    let Ok(reply) = replies.recv_async().await else {
        return Err(FleetError::Timeout { what: format!("no planner answered on {key}"), after: timeout });
    };
    match reply.result() {
        Ok(sample) => decode::<PlanReply>(&sample.payload().to_bytes())
            .map_err(|source| FleetError::Decode { what: format!("the planner's reply on {key}"), source }),
        Err(err) => Err(FleetError::Invalid {
            what: "the demonstration".into(),
            why: format!("the planner could not plan it: {}", String::from_utf8_lossy(&err.payload().to_bytes())),
        }),
    }
}
