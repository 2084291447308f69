//! Error classes and their exit statuses (DESIGN.md: 2 for bad input or configuration).
use std::fmt;

/// Bad input or configuration: the message names the file and the line or key. Exit status 2.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadInput(pub String);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// Shorthand for returning a `BadInput` through `anyhow`.
pub fn bad_input(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(msg.into()))
}

/// Exit status for an error: 2 when any cause is `BadInput`, 1 otherwise.
pub fn exit_status(err: &anyhow::Error) -> i32 {
    if err.chain().any(|c| c.downcast_ref::<BadInput>().is_some()) {
        2
    } else {
        1
    }
}

/// Write `radloc: <text>` to stderr. Never panics (`eprintln!` does when stderr is a terminal
/// that hung up): a warning must not cost the run its log.
pub fn warn(text: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr().lock(), "radloc: {text}");
}
