//! `avdc-finetune`: see `avdc::finetune_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::finetune_cmd::run_finetune(std::env::args_os()));
}
