//! Terminal output of every subcommand, so that no output failure panics (`println!` does on a closed
//! stdout, `eprintln!` on a full stderr): `outln!` writes a line to stdout and turns a closed pipe
//! (`rigel info | head -0`) into [`StdoutClosed`], which `cli::main` treats as a normal end; `errln!`
//! writes a line to stderr and drops it when stderr cannot take it (there is nowhere left to report that).

use std::fmt;
use std::io::Write;

/// Stdout was closed by its reader: the command stops and exits successfully.
#[derive(Debug)]
pub struct StdoutClosed;

impl fmt::Display for StdoutClosed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("stdout was closed")
    }
}

impl std::error::Error for StdoutClosed {}

/// Writes one line to stdout; see the module docs.
pub fn stdout_line(args: fmt::Arguments) -> Result<(), Box<dyn std::error::Error>> {
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{args}").and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Err(Box::new(StdoutClosed)),
        Err(e) => Err(format!("cannot write to stdout: {e}").into()),
    }
}

/// Writes one line to stderr, ignoring failure; see the module docs.
pub fn stderr_line(args: fmt::Arguments) {
    let _ = writeln!(std::io::stderr().lock(), "{args}");
}

/// `println!` that returns a `CliResult` error instead of panicking; use with `?`.
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::cli::output::stdout_line(format_args!($($arg)*))
    };
}

/// `eprintln!` that never panics.
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::cli::output::stderr_line(format_args!($($arg)*))
    };
}
