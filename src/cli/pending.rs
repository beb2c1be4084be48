//! Subcommands whose issues have not landed yet: they are listed in
//! `drive --help` so the shape of the tool is visible, and fail clearly.

use anyhow::{Result, bail};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    rest: Vec<String>,
}

pub fn run(command: &str, issue: u32) -> Result<()> {
    bail!("`drive {command}` is not yet implemented (tracked in issue #{issue})")
}
