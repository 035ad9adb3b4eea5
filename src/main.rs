//! `raidstore`: the command line (see the `raidstore` library, src/lib.rs).

use clap::Parser;

fn main() {
    raidstore::process::main(|| raidstore::cli::run(raidstore::cli::Cli::parse()));
}
