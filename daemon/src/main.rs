//! `dualvd`: the dualv daemon's command line. The subcommands' flags are in `cli/args.rs`,
//! what each one does in `cli/robot.rs` (the robot and its service) and `cli/lab.rs` (the
//! offline lab, cargo feature `lab`).

mod cli;

use std::process::ExitCode;

use clap::Parser;

/// Subcommands that drive hardware (or its emulation) and stop in a controlled way.
const CONTROLLED_STOP_COMMANDS: [&str; 3] = ["run", "emulate", "serve"];

fn main() -> ExitCode {
    // The stop handler first, before the command line is even parsed, so that a SIGTERM
    // in the process's first milliseconds is a controlled stop rather than a kill that
    // leaves no files. Only for the commands that stop in a controlled way: a simulation
    // keeps the default Ctrl-C.
    let first_arg = std::env::args().nth(1);
    let stop = if first_arg
        .as_deref()
        .is_some_and(|a| CONTROLLED_STOP_COMMANDS.contains(&a))
    {
        match dualv_runtime::rt::install_stop_handler() {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("dualvd: error: {e}");
                return ExitCode::from(dualvd::exit::EXIT_USAGE);
            }
        }
    } else {
        None
    };
    cli::dispatch(cli::Cli::parse().command, stop)
}
