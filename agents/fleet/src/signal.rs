//! Stop requests: Ctrl-C (`SIGINT`) or `SIGTERM` (a supervisor's stop, or its death through
//! `PR_SET_PDEATHSIG`), for every `pliant` process.

use std::future::pending;
use tokio::signal::unix::{signal, SignalKind};

/// Resolves on Ctrl-C or `SIGTERM`; never, for a signal whose handler cannot be installed.
pub async fn interrupted() {
    let term = async {
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                term.recv().await;
            }
            Err(_) => pending::<()>().await,
        }
    };
    let int = async {
        if tokio::signal::ctrl_c().await.is_err() {
            pending::<()>().await;
        }
    };
    tokio::select! {
        _ = term => {}
        _ = int => {}
    }
}

/// A flag that turns `true` on Ctrl-C or `SIGTERM`, watched by a task of the current tokio
/// runtime.
pub fn stop_request() -> tokio::sync::watch::Receiver<bool> {
    let (tx, rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        interrupted().await;
        let _ = tx.send(true);
    });
    rx
}
