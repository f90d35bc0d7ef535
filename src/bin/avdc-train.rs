//! `avdc-train`: see `avdc::train_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::train_cmd::run_train(std::env::args_os()));
}
