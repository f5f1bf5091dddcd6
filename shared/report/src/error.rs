//! The crate's single error type.

use std::path::PathBuf;

/// Everything that can go wrong while writing a run's outputs.
///
/// Every variant names the file, figure, series or column involved.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// A filesystem operation failed on `path`.
    #[error("I/O error on `{}`: {source}", path.display())]
    Io {
        /// The file or folder being read, written, renamed or removed.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },

    /// A path given to this crate cannot be used (e.g. `..` in a relative path).
    #[error("invalid path `{}`: {reason}", path.display())]
    InvalidPath {
        /// The offending path.
        path: PathBuf,
        /// Why it was refused.
        reason: &'static str,
    },

    /// An output folder would replace something that is not a run's output folder.
    #[error("`{}` exists and is not a Pliant output folder ({why}): not replacing it; pass another --out or remove it", path.display())]
    NotAnOutput {
        /// The folder that would be replaced.
        path: PathBuf,
        /// What it holds instead.
        why: String,
    },

    /// The plotting library failed while drawing or saving `figure`.
    #[error("cannot plot figure \"{figure}\": {message}")]
    Plot {
        /// Title of the figure.
        figure: String,
        /// The plotting library's message.
        message: String,
    },

    /// A run log (MCAP) could not be written, or a file read as one is not a whole, valid run
    /// log (not MCAP, truncated, corrupt).
    #[error("run log `{}`: {message}", path.display())]
    RunLog {
        /// The file being written or read.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },

    /// A kinesthetic take (MCAP) could not be written, or a file read as one is not a usable take
    /// (not MCAP, cut short, not a Pliant take, too few samples, another robot's).
    #[error("take `{}`: {message}", path.display())]
    Take {
        /// The file being written or read.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },

    /// A figure was given no series at all.
    #[error("figure \"{figure}\" has no series")]
    NoSeries {
        /// Title of the figure.
        figure: String,
    },

    /// A series' `x` and `y` have different lengths.
    #[error("series \"{series}\" of figure \"{figure}\" has {x_len} x values but {y_len} y values")]
    SeriesLength {
        /// Title of the figure.
        figure: String,
        /// Label of the series.
        series: String,
        /// Length of `x`.
        x_len: usize,
        /// Length of `y`.
        y_len: usize,
    },

    /// After dropping non-finite points (and non-positive `y` on a log axis)
    /// nothing was left to draw.
    #[error(
        "figure \"{figure}\" has no plottable points{}",
        if *log_y { " (a log y axis needs finite, positive y values)" } else { " (all values are non-finite)" }
    )]
    NoPlottableData {
        /// Title of the figure.
        figure: String,
        /// Whether the figure uses a log y axis.
        log_y: bool,
    },

    /// The embedded font could not be registered with the plotting library.
    #[error("cannot load the embedded plot font: {message}")]
    Font {
        /// What went wrong.
        message: String,
    },

    /// The header and the column list of a CSV table differ in length.
    #[error("CSV header has {header_len} names but {column_count} columns were given")]
    CsvHeader {
        /// Number of header names.
        header_len: usize,
        /// Number of columns.
        column_count: usize,
    },

    /// A CSV column is not as long as the first one.
    #[error("CSV column \"{column}\" (index {index}) has {len} values, expected {expected} (the length of column \"{first}\")")]
    CsvColumnLength {
        /// Header name of the offending column.
        column: String,
        /// Index of the offending column.
        index: usize,
        /// Its length.
        len: usize,
        /// Header name of the first column, whose length is the reference.
        first: String,
        /// The length of the first column.
        expected: usize,
    },
}

impl ReportError {
    /// Wraps an I/O error with the path it happened on.
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}
