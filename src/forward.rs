//! Handing a command to `raidstore-torch`. The commands that run libtorch (train,
//! runs, sweep, sim, eval, grpo) live in that second binary, so that every other
//! command starts without loading libtorch, whose static initialisers take about
//! 0.5 s of CPU in each process that links it.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::ffi::OsString;
use std::os::unix::process::CommandExt;

/// File name of the binary with the libtorch commands, beside `raidstore`.
pub const TORCH_BINARY: &str = "raidstore-torch";

/// The arguments of a command that runs in `raidstore-torch`, passed on as given
/// (its `--help` included).
#[derive(Args)]
pub struct Forwarded {
    /// Arguments of the command (`--help` lists them).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0..)]
    args: Vec<OsString>,
}

/// Replaces this process with `raidstore-torch` given this process's arguments,
/// so it parses them, prints and exits exactly as the command would here.
pub fn to_torch_binary() -> Result<()> {
    let exe = std::env::current_exe().context("locating the raidstore binary")?;
    let torch = exe.with_file_name(TORCH_BINARY);
    if !torch.is_file() {
        bail!(
            "this command runs in {TORCH_BINARY}, which is not beside {} (build both \
             binaries: `cargo build --bins`)",
            exe.display()
        );
    }
    let err = std::process::Command::new(&torch)
        .args(std::env::args_os().skip(1))
        .exec();
    Err(err).with_context(|| format!("starting {}", torch.display()))
}
