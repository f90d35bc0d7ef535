//! `avdc-ablate`: see `avdc::train_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::train_cmd::run_ablate(std::env::args_os()));
}
