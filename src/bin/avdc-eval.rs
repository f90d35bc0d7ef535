//! `avdc-eval`: see `avdc::train_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::train_cmd::run_eval(std::env::args_os()));
}
