//! `avdc-eval`: see `avdc::eval_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::eval_cmd::run_eval(std::env::args_os()));
}
