//! `avdc-demo`: the README quick start, see `avdc::demo` (exit codes in `--help`).
fn main() {
    std::process::exit(avdc::demo::run(std::env::args_os()));
}
