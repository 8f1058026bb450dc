//! Printing to stdout from the host binaries (`propnet`, `propnet-firmware-sim`) without the
//! panic `println!` raises when stdout is a pipe closed early (`... | head`).
//!
//! [`out!`](crate::out) and [`outln!`](crate::outln) are `print!` and `println!` that end the
//! process on a failed write: quietly (exit code 0) for a closed pipe, with a message and exit
//! code 1 for any other error.

use std::eprintln;

/// Ends the process after a failed write to stdout: exit code 0 for a closed pipe (the reader
/// has what it wanted), otherwise `program: writing to stdout: error` on stderr and exit code 1.
pub fn failed(program: &str, e: std::io::Error) -> ! {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    eprintln!("{program}: writing to stdout: {e}");
    std::process::exit(1);
}

/// `print!` to stdout, ending the process quietly when stdout was closed early instead of
/// panicking (see [`stdout::failed`](crate::stdout::failed)).
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = write!(std::io::stdout(), $($arg)*) {
            $crate::stdout::failed(
                option_env!("CARGO_BIN_NAME").unwrap_or(env!("CARGO_CRATE_NAME")),
                e,
            );
        }
    }};
}

/// `println!` to stdout, as [`out!`](crate::out).
#[macro_export]
macro_rules! outln {
    () => {
        $crate::out!("\n")
    };
    ($($arg:tt)*) => {
        $crate::out!("{}\n", format_args!($($arg)*))
    };
}
