//! The `smartrefine` command line.

mod cli;

use clap::Parser;

fn main() {
    let args = cli::Cli::parse();
    if let Err(e) = cli::run(args) {
        eprintln!("smartrefine: {e}");
        std::process::exit(2);
    }
}
