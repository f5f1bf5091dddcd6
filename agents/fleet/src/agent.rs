//! One joint's agent: holds the feedforward table and gains of the current trial, runs the online
//! law (24) on its own joint's encoder readings, publishes its state each tick, and uploads the
//! trial's log in one message at the end. It never uses another joint's data.
//!
//! Tables: a [`Table`] is acknowledged once it decodes with a matching checksum. When a trial
//! starts, the agent runs it on the table for that trial; if there is none (stale or missing), it
//! runs on its last valid table of the same length and says so (`table_trial` in its log differs
//! from the trial), and if it has none it sits the trial out.

use crate::bus::{decode_sample, publisher, put, send, Rejects};
use anyhow::Result;
use pliant_control::law::online_command;
use pliant_experiment::Experiment;
use pliant_model::VelocityFilter;
use pliant_msgs::{JointLog, Keys, Motor, Sensor, State, Table, TableAck, TrialStart};
use zenoh::Session;

struct Running {
    start: TrialStart,
    table: Table,
    filter: VelocityFilter,
    log: JointLog,
}

/// Runs joint `joint`'s agent until the session closes or `shutdown` fires.
pub async fn run(
    session: Session,
    e: &Experiment,
    keys: Keys,
    joint: usize,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> Result<()> {
    let rejects = Rejects::default();
    let _alive =
        session.liveliness().declare_token(keys.joint_alive(joint)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let tables = session.declare_subscriber(keys.ff(joint)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let trials = session.declare_subscriber(keys.trial()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let sensor = session.declare_subscriber(keys.sensor(joint)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let motor = publisher(&session, keys.motor(joint), false).await?;
    let state = publisher(&session, keys.state(joint), true).await?;
    tracing::info!(joint, robot = keys.robot_prefix(), "agent up");
    let mut latest: Option<Table> = None;
    let mut running: Option<Running> = None;
    loop {
        tokio::select! {
            _ = shutdown.changed() => return Ok(()),
            s = tables.recv_async() => {
                let Ok(sample) = s else { return Ok(()) };
                if let Some(t) = decode_sample::<Table>(&sample, &rejects) {
                    put(&session, &keys.ack(joint), &TableAck { trial: t.trial, len: t.len, checksum: t.checksum }).await?;
                    latest = Some(t);
                }
            }
            s = trials.recv_async() => {
                let Ok(sample) = s else { return Ok(()) };
                let Some(start) = decode_sample::<TrialStart>(&sample, &rejects) else { continue };
                let table = match &latest {
                    Some(t) if t.trial == start.trial && t.len == start.len => t.clone(),
                    Some(t) if t.len == start.len => {
                        tracing::warn!(joint, trial = start.trial, table_trial = t.trial, "no table for this trial: running on the last valid one");
                        t.clone()
                    }
                    _ => {
                        tracing::warn!(joint, trial = start.trial, "no valid table of the right length: sitting this trial out");
                        running = None;
                        continue;
                    }
                };
                let len = start.len as usize;
                running = Some(Running {
                    log: JointLog {
                        trial: start.trial,
                        len: start.len,
                        table_checksum: table.checksum,
                        q_rad: Vec::with_capacity(len),
                        qd_rad_per_s: Vec::with_capacity(len),
                        r_rad: Vec::with_capacity(len),
                        r_ff_rad: Vec::with_capacity(len),
                    },
                    filter: VelocityFilter::new(&e.sensors, start.dt_s),
                    start,
                    table,
                });
            }
            s = sensor.recv_async() => {
                let Ok(sample) = s else { return Ok(()) };
                let Some(m) = decode_sample::<Sensor>(&sample, &rejects) else { continue };
                let Some(run) = running.as_mut() else { continue };
                let j = m.seq as usize;
                if m.trial != run.start.trial || j != run.log.q_rad.len() || j >= run.table.r_ff_rad.len() {
                    continue;
                }
                let qd = if j == 0 { run.filter.reset(m.q_rad) } else { run.filter.update(m.q_rad) };
                let t = &run.table;
                let r = online_command(t.r_ff_rad[j], t.kp_on[j], t.kd_on[j], t.qhat_rad[j], t.qhat_rate_rad_per_s[j], m.q_rad, qd);
                send(&motor, &Motor { trial: m.trial, seq: m.seq, r_rad: r, d_rad: t.d_rad[j] }).await?;
                run.log.q_rad.push(m.q_rad);
                run.log.qd_rad_per_s.push(qd);
                run.log.r_rad.push(r);
                run.log.r_ff_rad.push(t.r_ff_rad[j]);
                let st = State {
                    trial: m.trial,
                    seq: m.seq,
                    t_s: m.t_s,
                    q_rad: m.q_rad,
                    qd_rad_per_s: qd,
                    r_rad: r,
                    d_rad: t.d_rad[j],
                    e_rad: t.qhat_rad[j] - m.q_rad,
                    e_rate_rad_per_s: t.qhat_rate_rad_per_s[j] - qd,
                };
                send(&state, &st).await?;
                if run.log.q_rad.len() == run.start.len as usize {
                    if let Some(done) = running.take() {
                        put(&session, &keys.log(joint), &done.log).await?;
                        tracing::debug!(joint, trial = done.log.trial, rejected = rejects.count(), "trial log uploaded");
                    }
                }
            }
        }
    }
}
