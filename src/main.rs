//! The `smartrefine` command line.

mod cli;

use clap::Parser;

fn main() {
    // `RUST_LOG=wgpu_core=info` (or `debug`, ...) shows the engine's and wgpu's messages;
    // nothing is logged unless it is set.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("off")).init();
    let args = cli::Cli::parse();
    if let Err(e) = cli::run(args) {
        eprintln!("smartrefine: {e}");
        // The library names its own terms; the command line says which option to type.
        if matches!(e, smartrefine::Error::Device(_)) {
            eprintln!("smartrefine: (on the command line, `--device cpu` runs the CPU path)");
        }
        std::process::exit(2);
    }
}
