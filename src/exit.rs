//! Exit codes shared by the avdc binaries, and the error printer.
//!
//! Why fixed numbers: job arrays and CI scripts branch on them (retry a locked run, fail a conversion that
//! rejected inputs), so they are part of the interface and documented in every `--help`.

/// Finished, nothing rejected.
pub const OK: i32 = 0;
/// Failed (I/O, corrupt input that stops the run, `--strict` stop).
pub const ERROR: i32 = 1;
/// Bad command line.
pub const USAGE: i32 = 2;
/// The output folder is locked by another run.
pub const LOCKED: i32 = 3;
/// Finished, but inputs were rejected (listed in the manifest) or `verify` found problems.
pub const REJECTS: i32 = 4;

/// The exit-code paragraph appended to every `--help`.
pub const HELP: &str = "Exit codes: 0 done; 1 error; 2 usage; 3 output folder locked by another run; \
4 finished but inputs were rejected (see manifest.json `rejects`) or verification found problems.";

/// Prints an error with its whole cause chain to stderr.
fn print_error(tool: &str, err: &anyhow::Error) {
    eprintln!("{tool}: error: {err}");
    for cause in err.chain().skip(1) {
        eprintln!("  caused by: {cause}");
    }
}

/// Parses arguments with clap; on `--help`/`--version` prints and returns `Err(0)`, on bad usage `Err(2)`.
fn parse<P: clap::Parser>(args: impl IntoIterator<Item = std::ffi::OsString>) -> Result<P, i32> {
    P::try_parse_from(args).map_err(|e| {
        let code = if e.use_stderr() { USAGE } else { OK };
        let _ = e.print();
        code
    })
}

/// A command-line value that is wrong in a way clap cannot see (exit code 2); the message names the flag.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Usage(pub String);

/// An output folder held by another process (exit code 3).
#[derive(Debug, thiserror::Error)]
#[error("{0}: locked by another run")]
pub struct Locked(pub String);

/// The exit code of a failed command: the first error in the chain that says more than "error" decides (a
/// lock held by another process 3, a bad command-line value 2, everything rejected 4), else 1. The one map from
/// errors to exit codes; every tool's `main` goes through [`main`].
pub fn exit_code(err: &anyhow::Error) -> i32 {
    use avdc_checkpoints::LockError;
    use avdc_ingest::pipeline::IngestError;
    use avdc_train::device::DeviceError;
    use avdc_train::trainer::{RunConfigError, TrainError};
    let lock = |e: &LockError| match e {
        // A --run/--out folder that is not the tool's own is a wrong argument.
        LockError::NotOwned { .. } => USAGE,
        _ => LOCKED,
    };
    let config = |e: &RunConfigError| match e {
        // The command line asked for it: a bad --set, or one a resume may not change.
        RunConfigError::Override { .. } | RunConfigError::ChangedOnResume { .. } => USAGE,
        _ => ERROR,
    };
    let train = |e: &TrainError| match e {
        TrainError::Locked(e) => lock(e),
        TrainError::Usage { .. } | TrainError::NoConfig(_) => USAGE,
        TrainError::Config(e) => config(e),
        _ => ERROR,
    };
    for cause in err.chain() {
        if let Some(e) = cause.downcast_ref::<TrainError>() {
            return train(e);
        }
        if let Some(e) = cause.downcast_ref::<avdc_finetune::FinetuneError>() {
            return match e {
                avdc_finetune::FinetuneError::Train(e) => train(e),
                avdc_finetune::FinetuneError::Config(e) => config(e),
                avdc_finetune::FinetuneError::ModelMismatch { .. } => ERROR,
            };
        }
        if let Some(e) = cause.downcast_ref::<RunConfigError>() {
            return config(e);
        }
        if let Some(e) = cause.downcast_ref::<LockError>() {
            return lock(e);
        }
        if let Some(e) = cause.downcast_ref::<IngestError>() {
            return match e {
                IngestError::Usage(_) | IngestError::Undetected(_) => USAGE,
                IngestError::Locked(_) => LOCKED,
                // Every input rejected: the rejects are the news (4); nothing found at all is an error (1).
                IngestError::Nothing { rejects, .. } if !rejects.is_empty() => REJECTS,
                _ => ERROR,
            };
        }
        if cause.is::<Usage>() {
            return USAGE;
        }
        if let Some(e) = cause.downcast_ref::<DeviceError>() {
            // A bad name is a usage error; a machine without the GPU stack is an error.
            return if e.is_usage() { USAGE } else { ERROR };
        }
        if cause.is::<Locked>() {
            return LOCKED;
        }
    }
    ERROR
}

/// The `main` of every tool: parses `args` into `P` (`--help`/`--version` exit 0, bad usage 2), runs `run`,
/// and on an error prints it with its causes and returns [`exit_code`]. `run` returns the code of a success
/// (0, or 4 when it finished with rejects).
pub fn main<P: clap::Parser>(
    tool: &str,
    args: impl IntoIterator<Item = std::ffi::OsString>,
    run: impl FnOnce(P) -> anyhow::Result<i32>,
) -> i32 {
    let parsed = match parse::<P>(args) {
        Ok(p) => p,
        Err(code) => return code,
    };
    match run(parsed) {
        Ok(code) => code,
        Err(e) => {
            print_error(tool, &e);
            exit_code(&e)
        }
    }
}
