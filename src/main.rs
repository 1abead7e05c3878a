//! The `rigel` command-line tool: parses arguments and hands each subcommand to `cli`.

#![forbid(unsafe_code)]

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
