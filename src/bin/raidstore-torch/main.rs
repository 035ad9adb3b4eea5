//! `raidstore-torch`: the commands that run libtorch. `raidstore` hands them to
//! this binary (see `raidstore::forward`), so its other commands start without
//! loading libtorch. Run directly, it takes the same arguments as `raidstore`.

use clap::{Parser, Subcommand};
use raidstore::cli::{open_store, StoreArg};
use raidstore::process::block_on;

mod sim_cli;
mod train_cli;

/// Data pipeline and feature store for retrieval-augmented inverse dynamics: the
/// commands that train and run policies.
#[derive(Parser)]
// Named `raidstore` in usage and errors: users run it through `raidstore`.
#[command(name = "raidstore", bin_name = "raidstore", version, about)]
struct Cli {
    #[command(flatten)]
    store: StoreArg,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train RAID, direct-MLP or kNN on a pinned bank; writes runs/<run_id>/.
    Train(Box<train_cli::TrainArgs>),
    /// Finished training runs: list, show.
    #[command(subcommand)]
    Runs(train_cli::RunsCommand),
    /// Validation MSE vs number of demos for several models, protocols and seeds (resumable).
    Sweep(Box<train_cli::SweepArgs>),
    /// The real LIBERO simulator: scripted-expert demonstrations.
    #[command(subcommand)]
    Sim(sim_cli::SimCommand),
    /// Closed-loop evaluation of a trained run in the real LIBERO simulator; writes runs/<eval_id>/.
    Eval(Box<sim_cli::EvalArgs>),
    /// GRPO fine-tuning of a RAID run in the real LIBERO simulator (bank pinned; resumable).
    Grpo(Box<sim_cli::GrpoArgs>),
}

fn main() {
    raidstore::process::main(|| {
        let cli = Cli::parse();
        block_on(async move {
            let store = open_store(&cli.store.store)?;
            match cli.command {
                Command::Train(a) => train_cli::train(&store, *a).await,
                Command::Runs(cmd) => train_cli::runs(&store, cmd).await,
                Command::Sweep(a) => train_cli::run_sweep(&store, *a).await,
                Command::Sim(cmd) => sim_cli::sim(&store, cmd).await,
                Command::Eval(a) => sim_cli::eval(&store, *a).await,
                Command::Grpo(a) => sim_cli::grpo(&store, *a).await,
            }
        })
    });
}
