//! `planloc router`: a Zenoh router for the fleet, built from the same zenoh crate as the nodes
//! (the zenohd binary is the same runtime plus plugins planloc does not use).

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

/// Run a Zenoh router: robots connect to it as clients, the cloud as a client (or peer), and it
/// carries their traffic; with access rules it is where the fleet's rules are enforced. Runs
/// until Ctrl-C or SIGTERM. See ops/config/router.toml.
#[derive(Debug, Args)]
pub struct RouterArgs {
    /// Router config (TOML; `planloc config defaults router` prints one).
    #[arg(long)]
    config: PathBuf,
}

pub fn run(args: RouterArgs) -> Result<()> {
    let config = planloc_config::load_router(&args.config)?;
    let session = planloc_config::session::open_session_blocking(&config.fleet).context("starting the router")?;
    let z = &config.fleet.zenoh;
    tracing::info!(
        "routing fleet {} on {:?} (zenoh id {}; connect {:?}; access rules {})",
        config.fleet.name,
        z.listen,
        session.zid(),
        z.connect,
        z.access_control.as_ref().map_or("off".to_owned(), |p| p.display().to_string())
    );
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(crate::node_cmd::until_stopped())?;
    tracing::info!("stopping the router");
    drop(session);
    Ok(())
}
