//! `avdc-sample`: see `avdc::sample_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::sample_cmd::run_sample(std::env::args_os()));
}
