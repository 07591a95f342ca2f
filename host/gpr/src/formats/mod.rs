//! Readers of GPR file formats.

pub mod cmu;
pub mod dt1;
pub mod dzt;

use std::path::{Path, PathBuf};

use crate::GprLine;

/// A file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Sensors & Software DT1 with its HD header file.
    Dt1,
    /// GSSI DZT.
    Dzt,
    /// A CMU-GPR sequence folder.
    CmuGpr,
}

impl Format {
    /// The name `inspect` prints.
    pub fn name(&self) -> &'static str {
        match self {
            Format::Dt1 => "dt1",
            Format::Dzt => "dzt",
            Format::CmuGpr => "cmu-gpr",
        }
    }
}

/// What is wrong with a file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReadErrorKind {
    /// The file could not be read.
    #[error("cannot read: {0}")]
    Io(String),
    /// The extension names no format this reads.
    #[error("unknown format (expected .DT1, .DZT or a CMU-GPR sequence folder)")]
    UnknownFormat,
    /// A sequence folder's file is malformed (the message names the file and line).
    #[error("{0}")]
    Sequence(String),
    /// A header field is missing.
    #[error("header field {0} is missing")]
    MissingField(&'static str),
    /// A header field has an impossible value.
    #[error("header field {field} is {value}: {why}")]
    BadField {
        /// The field.
        field: &'static str,
        /// Its value, as text.
        value: String,
        /// What it should be.
        why: &'static str,
    },
    /// The file ends inside a trace.
    #[error("the file ends inside trace {trace} ({complete} complete traces before it)")]
    Truncated {
        /// The trace cut short (from 0).
        trace: usize,
        /// Complete traces before it.
        complete: usize,
    },
    /// The sizes in the headers do not add up with the file.
    #[error("sizes do not add up: {0}")]
    Inconsistent(String),
}

/// A GPR file that cannot be read, with where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {}{kind}", path.display(), match kind {
    ReadErrorKind::Sequence(_) => String::new(),
    _ => format!("at byte {offset}: "),
})]
pub struct ReadError {
    /// The file.
    pub path: PathBuf,
    /// Byte offset in it of the problem.
    pub offset: u64,
    /// What is wrong.
    pub kind: ReadErrorKind,
}

impl ReadError {
    fn new(path: &Path, offset: u64, kind: ReadErrorKind) -> Self {
        Self {
            path: path.to_path_buf(),
            offset,
            kind,
        }
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, ReadError> {
    std::fs::read(path).map_err(|e| ReadError::new(path, 0, ReadErrorKind::Io(e.to_string())))
}

/// Reads a GPR line, choosing the reader by extension (`.DT1` or `.DZT`, any case), or a
/// CMU-GPR sequence folder.
pub fn read(path: &Path) -> Result<GprLine, ReadError> {
    if cmu::is_sequence(path) {
        return cmu::read(path);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("dt1") => dt1::read(path),
        Some("dzt") => dzt::read(path),
        _ => Err(ReadError::new(path, 0, ReadErrorKind::UnknownFormat)),
    }
}
