//! The HTTP service (being written): `trigrasp serve`.

use anyhow::Result;

/// Options of `trigrasp serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "TRIGRASP_ADDR", default_value = "0.0.0.0:8080")]
    pub addr: String,
}

/// Runs the service until SIGTERM or Ctrl-C.
pub fn run(_args: ServeArgs) -> Result<()> {
    anyhow::bail!("the service is not built yet")
}
