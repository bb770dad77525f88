//! The `dpdata` command: parse, run, map the outcome to an exit code (0 ok, 1 failure, 2 usage).

mod cli;
mod episode_table;
mod rebuild;
mod requests;

use std::process::ExitCode;

use clap::Parser;

/// The allocator training wants (per-thread heaps, freed memory kept between steps).
#[global_allocator]
static ALLOCATOR: dpdata_train::Allocator = dpdata_train::Allocator;

fn main() -> ExitCode {
    // First, while this is the only thread: the environment settings training wants.
    dpdata_train::prepare_process();
    let args = cli::Cli::parse();
    let json = args.json();
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            let message = format!("{error:#}");
            if json {
                println!("{}", serde_json::json!({ "ok": false, "error": message }));
            }
            eprintln!("error: {message}");
            // Another rebuild holds the root: EX_TEMPFAIL, so a scheduler tries again later.
            if error.downcast_ref::<rebuild::Busy>().is_some() {
                return ExitCode::from(75);
            }
            ExitCode::from(1)
        }
    }
}
