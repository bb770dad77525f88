//! The `dpdata` command: parse, run, map the outcome to an exit code ([`Exit`]: 0 ok, 1 failure,
//! 2 usage, 75 busy).

mod cli;

use std::process::ExitCode;

use clap::Parser;

/// The allocator training wants (per-thread heaps, freed memory kept between steps).
#[global_allocator]
static ALLOCATOR: dpdata_train::Allocator = dpdata_train::Allocator;

/// Every exit code `dpdata` gives (the README's list is this one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Exit {
    /// The command did what it was asked.
    Ok = 0,
    /// It failed: the message names the file, key, topic or episode (or `check` found errors).
    Failure = 1,
    /// The command line is wrong: a flag or value clap refused.
    Usage = 2,
    /// Another `dpdata rebuild` holds the root (`EX_TEMPFAIL`): a scheduler tries again later.
    Busy = 75,
}

impl From<Exit> for ExitCode {
    fn from(exit: Exit) -> ExitCode {
        ExitCode::from(exit as u8)
    }
}

/// The exit of a command that failed with `error`.
fn failed(error: &anyhow::Error) -> Exit {
    if error
        .downcast_ref::<dpdata_datasets::rebuild::Busy>()
        .is_some()
    {
        Exit::Busy
    } else {
        Exit::Failure
    }
}

fn main() -> ExitCode {
    // First, while this is the only thread: the environment settings training wants.
    dpdata_train::prepare_process();
    let args = match cli::Cli::try_parse() {
        Ok(args) => args,
        Err(usage) => {
            // --help and --version end here too, on stdout, successfully.
            if !usage.use_stderr() {
                let _ = usage.print();
                return Exit::Ok.into();
            }
            // A command line that does not parse still asked for JSON if `--json` is in it.
            if std::env::args().skip(1).any(|a| a == "--json") {
                let message = usage.render().to_string();
                println!(
                    "{}",
                    serde_json::json!({ "ok": false, "usage": true, "error": message.trim() })
                );
            }
            let _ = usage.print();
            return Exit::Usage.into();
        }
    };
    let json = args.json_errors();
    match cli::run(args) {
        Ok(()) => Exit::Ok.into(),
        Err(error) => {
            let message = format!("{error:#}");
            if json {
                println!("{}", serde_json::json!({ "ok": false, "error": message }));
            }
            eprintln!("error: {message}");
            failed(&error).into()
        }
    }
}
