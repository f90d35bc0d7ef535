//! `avdc-ablate`: see `avdc::ablate_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::ablate_cmd::run_ablate(std::env::args_os()));
}
