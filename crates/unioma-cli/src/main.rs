//! `unioma`: structure-aware multimodal alignment from the command line.

// `deny`, not `forbid`: `allocator` sets glibc's malloc parameters, the one unsafe call.
#![deny(unsafe_code)]

mod allocator;
mod arrays;
mod bench;
mod bench_train;
mod data;
mod error;
mod examples;
mod experiment;
mod kernel;
mod lowrank;
mod solve;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Structure-aware multimodal alignment: Gromov–Wasserstein distances and barycenters.
#[derive(Debug, Parser)]
#[command(name = "unioma", version, about)]
struct Cli {
    /// Memory budget for arrays sized by files or options (bytes, or with K/M/G/T; default
    /// 8G, or UNIOMA_MEMORY_BUDGET): larger inputs and sizes are refused before allocating.
    #[arg(long, global = true, value_name = "BYTES")]
    memory_budget: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Gromov–Wasserstein between two structure matrices.
    Gw(solve::GwArgs),
    /// Weighted GW barycenter of several structure matrices.
    Barycenter(solve::BarycenterArgs),
    /// Low-rank GW between two point clouds (memory linear in the points).
    LowrankGw(lowrank::LowRankArgs),
    /// Datasets: generate (built-in, structural-gap, MuJoCo), import, inspect, preview, baseline.
    Data {
        #[command(subcommand)]
        which: data::DataCommand,
    },
    /// Input-space kernel (RBF, cosine, linear, TCK) of features or series.
    Kernel(kernel::KernelArgs),
    /// Demonstration on built-in example data: GW and a barycenter of three point clouds.
    Demo(solve::DemoArgs),
    /// Train encoders with a contrastive objective and, optionally, the GW structural term.
    /// With no config: UniOMA (Pairwise+GW) on the built-in pushing data, a short schedule.
    Train(train::TrainArgs),
    /// Evaluate a trained run: probes, pair discrimination, retrieval mAP, structure, lambda.
    Eval(experiment::EvalArgs),
    /// Run an experiment grid (datasets x methods x seeds), resumably, optionally one shard.
    Experiment(experiment::ExperimentArgs),
    /// Tables (Markdown, CSV) and figures (PNG, SVG) from an experiment folder.
    Report(experiment::ReportArgs),
    /// Benchmarks, with ratios against POT when a Python with POT is given.
    Bench {
        #[command(subcommand)]
        which: bench::BenchCommand,
    },
}

/// burn's default device is where it puts the AdamW moments of a loaded checkpoint (moved to
/// the run's device at the next step); in a build with a GPU backend that default is the GPU,
/// which a CPU run on a machine without a GPU driver must not touch. The CPU unless the user
/// says otherwise; set before any thread starts.
fn default_burn_device() {
    if std::env::var_os("BURN_DEVICE").is_none() {
        std::env::set_var("BURN_DEVICE", "flex");
    }
}

/// Sets `f` on `cmd` and every subcommand below it.
fn everywhere(cmd: clap::Command, f: fn(clap::Command) -> clap::Command) -> clap::Command {
    let mut cmd = f(cmd);
    let names: Vec<String> = cmd
        .get_subcommands()
        .map(|c| c.get_name().to_string())
        .collect();
    for name in names {
        cmd = cmd.mut_subcommand(name, |c| everywhere(c, f));
    }
    cmd
}

/// The arguments, with negative numbers read as values (`--epsilon -1` is refused by the
/// option's own check, not taken for a flag).
fn parse_args() -> Result<Cli, clap::Error> {
    use clap::{CommandFactory, FromArgMatches};
    let cmd = everywhere(Cli::command(), |c| c.allow_negative_numbers(true));
    Cli::from_arg_matches(&cmd.get_matches())
}

fn main() -> ExitCode {
    allocator::keep_freed_memory();
    default_burn_device();
    let cli = match parse_args() {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    if let Some(b) = &cli.memory_budget {
        match unioma_io::budget::parse_bytes(b) {
            Ok(bytes) => unioma_io::budget::set_budget(bytes),
            Err(e) => {
                eprintln!("error: --memory-budget: {e}");
                return ExitCode::from(2);
            }
        }
    } else if let Err(e) = unioma_io::budget::budget() {
        eprintln!("error: {}: {e}", unioma_io::budget::ENV_VAR);
        return ExitCode::from(2);
    }
    let result = match cli.command {
        Command::Gw(a) => solve::gw(a),
        Command::Barycenter(a) => solve::barycenter(a),
        Command::LowrankGw(a) => lowrank::lowrank_gw(a),
        Command::Kernel(a) => kernel::kernel(a),
        Command::Data { which } => data::run(which),
        Command::Demo(a) => solve::demo(a),
        Command::Bench { which } => bench::run(which),
        Command::Train(a) => train::train(a),
        Command::Eval(a) => experiment::eval(a),
        Command::Experiment(a) => experiment::experiment(a),
        Command::Report(a) => experiment::report_cmd(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
