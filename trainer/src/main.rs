//! `trainer`: the dcbf command line. See `trainer --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = dcbf_trainer::Cli::parse();
    match dcbf_trainer::run(&cli, &mut std::io::stdout().lock()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
