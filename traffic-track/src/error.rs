//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `traffic-track`.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// A MOTChallenge text file could not be read or written.
    #[error("{action} MOTChallenge file {path}: {source}")]
    Io {
        /// What was being done ("reading", "writing", "renaming into place").
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },

    /// A line of a MOTChallenge text file does not parse.
    #[error(
        "{path}:{line}: field {field} ({value:?}) {problem}; expected MOTChallenge rows \
         `frame,id,left,top,width,height,conf[,x,y,z]`"
    )]
    Parse {
        /// The file (or `<memory>` for text parsed from a string).
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The name of the offending field (`frame`, `id`, `left`, `top`, `width`, `height`,
        /// `conf`, `x`, `y`, `z`, or `columns` when the row has the wrong number of fields).
        field: &'static str,
        /// The text found in that field (the whole line for `columns`).
        value: String,
        /// What is wrong with it.
        problem: String,
    },

    /// A tracker or metric parameter is outside its valid range.
    #[error("invalid parameter {name} = {value}: {expected}")]
    InvalidParameter {
        /// The builder method / parameter name.
        name: &'static str,
        /// The value given, formatted.
        value: String,
        /// The valid range.
        expected: &'static str,
    },

    /// A cost matrix for the assignment solver is malformed.
    #[error("assignment cost matrix {rows}×{cols}: {problem}")]
    Assignment {
        /// Number of rows.
        rows: usize,
        /// Number of columns.
        cols: usize,
        /// What is wrong (wrong length, NaN entries, infeasible).
        problem: String,
    },
}

/// Result alias of this crate.
pub type Result<T, E = TrackError> = std::result::Result<T, E>;
