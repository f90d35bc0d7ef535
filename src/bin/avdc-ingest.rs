//! `avdc-ingest`: see `avdc::ingest_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::ingest_cmd::main_exit_code());
}
