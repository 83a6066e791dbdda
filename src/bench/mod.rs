//! Benchmarks that chart time against error (`isomill bench …`). Measured, never asserted in
//! tests.
//!
//! The pure parts (error statistics, charts, tables, the settings grid, the target checks)
//! are unit-tested; [`render::run`] strings them together around the renderer.

pub mod chart;
pub mod cl_surface;
pub mod cpu;
pub mod csv;
pub mod fill;
pub mod misses;
pub mod plan;
pub mod render;
pub mod shading;
pub mod stepping;
pub mod stream;
pub mod tables;
pub mod targets;
pub mod toolpath;
pub mod truth;
pub mod views;

use std::path::PathBuf;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum BenchError {
    #[error("bench render `{what}`: {source}")]
    Render {
        what: String,
        source: crate::render::RenderError,
    },
    #[error("bench `{what}`: {source}")]
    Size {
        what: String,
        source: misses::SizeMismatch,
    },
    #[error("bench fill: {0}")]
    Fill(#[from] crate::fill::FillError),
    #[error(transparent)]
    Csv(#[from] csv::CsvError),
    #[error(transparent)]
    Chart(#[from] chart::ChartError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}
