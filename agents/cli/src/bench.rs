//! `pliant bench`: speed figures measured in one run, medians over repetitions.

use anyhow::Result;
use std::path::Path;

pub fn run(_configs: &Path, _quick: bool) -> Result<()> {
    anyhow::bail!("not yet")
}
