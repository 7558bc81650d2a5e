//! `cwyc`: the command-line program of the CWYC reimplementation.
//!
//! Subcommands: `env` (inspect and render the arena) and `bench` (throughput measurements).
//! Errors are printed with their whole cause chain and exit with code 2.

use std::process::ExitCode;

use clap::Parser;

mod bench;
mod env_cmd;

// mimalloc: candle's training step allocates many short-lived 256 KiB tensors; with glibc malloc
// each is freshly mmapped and page-faulted (guides/perf-candle.md §6.1, −25 to −33 % per step).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Control What You Can: an intrinsically motivated agent with task planning.
#[derive(Parser, Debug)]
#[command(name = "cwyc", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Inspect and render the arena.
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
    /// Throughput benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Env(cmd) => env_cmd::run(cmd),
        Command::Bench(cmd) => bench::run(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
