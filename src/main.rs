//! The `smartrefine` command line.

mod cli;

use clap::Parser;

fn main() {
    // Rust ignores SIGPIPE, so printing into a closed pipe (`smartrefine info | head -3`) would
    // panic; a command-line tool ends quietly there instead, as the shell's own tools do.
    #[cfg(unix)]
    // SAFETY: called first thing in `main`, before any other thread exists; SIG_DFL is a
    // valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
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
