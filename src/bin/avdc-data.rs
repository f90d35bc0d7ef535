//! `avdc-data`: see `avdc::data_cmd` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::data_cmd::run(std::env::args_os()));
}
