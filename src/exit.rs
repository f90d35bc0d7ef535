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
pub fn print_error(tool: &str, err: &anyhow::Error) {
    eprintln!("{tool}: error: {err}");
    for cause in err.chain().skip(1) {
        eprintln!("  caused by: {cause}");
    }
}

/// Parses arguments with clap; on `--help`/`--version` prints and returns `Err(0)`, on bad usage `Err(2)`.
pub fn parse<P: clap::Parser>(
    args: impl IntoIterator<Item = std::ffi::OsString>,
) -> Result<P, i32> {
    P::try_parse_from(args).map_err(|e| {
        let code = if e.use_stderr() { USAGE } else { OK };
        let _ = e.print();
        code
    })
}
