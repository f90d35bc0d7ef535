//! `avdc-ingest-bench`: see `avdc::bench`.
fn main() {
    std::process::exit(avdc::bench::run(std::env::args_os()));
}
