//! The `rigel` command-line tool: parses arguments and hands each subcommand to `cli`.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
