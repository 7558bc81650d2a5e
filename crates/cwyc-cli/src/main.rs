//! `cwyc`: the command-line program of the CWYC reimplementation.
//!
//! Subcommands: `train`, `eval`, `reachability`, `graph`, `surprise`, `config`, `presets` (the
//! experiments of `cwyc_core::experiment`), `env` (inspect and render the arena) and `bench`
//! (throughput measurements). The program parses arguments, shows progress, handles signals
//! and prints; everything it runs is in the libraries.
//! Errors are printed with their whole cause chain and exit with code 2. A training run stopped
//! by SIGINT/SIGTERM after writing its checkpoint is no error: it prints what happened and the
//! exact command that continues it (`cwyc train --run-dir D --resume auto`), without `error:`,
//! and exits with code 3 (`EXIT_INTERRUPTED`), so a batch script can tell "stopped cleanly"
//! from a failure.
//! Everything printed to stdout goes through `out!` / `outln!`, which return a failed write
//! (a full disk, `/dev/full`) as such an error naming stdout instead of panicking as `print!`
//! does; a closed pipe still ends the program through SIGPIPE (`default_sigpipe`).

use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;

/// `print!` that returns a failed write to stdout as an error (`anyhow::Result<()>`).
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::write_stdout(format_args!($($arg)*))
    };
}

/// `println!` that returns a failed write to stdout as an error (`anyhow::Result<()>`).
macro_rules! outln {
    () => {
        $crate::write_stdout(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::write_stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

mod bench;
mod env_cmd;
mod progress;
mod train_cmd;

// mimalloc: candle's training step allocates many short-lived 256 KiB tensors; with glibc malloc
// each is freshly mmapped and page-faulted (docs/sac.md P4, −25 to −33 % per step).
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
    /// Train an agent (writes config.toml, log.mcap, checkpoints/, summary.json).
    Train(train_cmd::TrainArgs),
    /// Per-task success of a run's newest checkpoint.
    Eval(train_cmd::EvalArgs),
    /// Success of bringing a task's object to every point of a grid (Fig. 4b).
    Reachability(train_cmd::ReachabilityArgs),
    /// The learned task graph B (Fig. 3b/c).
    Graph(train_cmd::GraphArgs),
    /// Recall and precision of a run's surprise (S13–S14) against the physics' interaction
    /// events.
    Surprise(train_cmd::SurpriseArgs),
    /// Print the merged, validated config.
    Config(train_cmd::ConfigArgs),
    /// List the agent and arena presets.
    Presets,
    /// Inspect and render the arena.
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
    /// Throughput benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

/// Learners and rollouts run on our own threads (one learner per thread at a time), so candle's
/// intra-op parallelism must be off: it reads `RAYON_NUM_THREADS` (matmuls) and
/// `CANDLE_NUM_THREADS` (elementwise) from the environment (docs/sac.md). A user's explicit
/// setting is kept.
#[allow(unsafe_code)]
fn single_threaded_kernels() {
    for var in ["RAYON_NUM_THREADS", "CANDLE_NUM_THREADS"] {
        if std::env::var_os(var).is_none() {
            // SAFETY: called at the start of `main`, before this program starts any thread, so
            // nothing reads the environment concurrently.
            unsafe { std::env::set_var(var, "1") };
        }
    }
}

/// A closed stdout (`cwyc eval … | head -1`) ends the program quietly, as it does any Unix
/// filter, instead of a write error: Rust ignores SIGPIPE by default, so its default action is
/// restored.
#[allow(unsafe_code)]
fn default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called at the start of `main`, before any thread exists; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Writes `args` to stdout and flushes it, so that a failed write is this call's error (named
/// "writing to stdout") and not lost in stdout's buffer or turned into a panic.
fn write_stdout(args: std::fmt::Arguments<'_>) -> anyhow::Result<()> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    stdout
        .write_fmt(args)
        .and_then(|()| stdout.flush())
        .context("writing to stdout")
}

/// The exit code of a run that a signal stopped after its checkpoint was written.
const EXIT_INTERRUPTED: u8 = 3;

fn main() -> ExitCode {
    default_sigpipe();
    let cli = Cli::parse();
    single_threaded_kernels();
    let result = match cli.command {
        Command::Train(a) => train_cmd::run_train(a),
        Command::Eval(a) => train_cmd::run_eval(a),
        Command::Reachability(a) => train_cmd::run_reachability(a),
        Command::Graph(a) => train_cmd::run_graph(a),
        Command::Surprise(a) => train_cmd::run_surprise(a),
        Command::Config(a) => train_cmd::run_config(a),
        Command::Presets => train_cmd::run_presets(),
        Command::Env(cmd) => env_cmd::run(cmd),
        Command::Bench(cmd) => bench::run(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            let interrupted = matches!(
                err.downcast_ref::<cwyc_core::experiment::Error>(),
                Some(cwyc_core::experiment::Error::Interrupted { .. })
            );
            if interrupted {
                // A stop on request is no error: what happened and the command that continues
                // the run (the outermost context, `train_cmd::with_flags`).
                eprintln!("{err}");
                ExitCode::from(EXIT_INTERRUPTED)
            } else {
                eprintln!("error: {}", message(&err));
                ExitCode::from(2)
            }
        }
    }
}

/// The error and its causes, `: `-separated, leaving out a cause whose text the message
/// already holds (our typed errors print their source themselves, and so do some of our
/// dependencies' errors, so `{err:#}` would repeat it).
fn message(err: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}
