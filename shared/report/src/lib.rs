//! Run outputs for Pliant: PNG/SVG line charts ([`plot`]), CSV tables
//! ([`csv`]) and crash-safe output folders and files ([`output`]).
//!
//! Plots use an embedded DejaVu Sans font, so rendering never depends on the
//! fonts installed on the machine.

pub mod csv;
mod error;
pub mod output;
pub mod plot;

pub use crate::csv::columns_to_csv;
pub use error::ReportError;
pub use output::{write_file_atomic, OutputDir};
pub use plot::{render, render_png, Figure, Series};
