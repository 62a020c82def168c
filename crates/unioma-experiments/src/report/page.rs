//! The report page as it is written: Markdown, the CSV of every table, the figures drawn.

use std::path::{Path, PathBuf};

use crate::{ExperimentError, Result};

/// What [`report`] wrote.
#[derive(Debug, Clone, Default)]
pub struct Written {
    /// The Markdown page.
    pub markdown: PathBuf,
    /// The CSV table.
    pub csv: PathBuf,
    /// PNG figures (each with an SVG twin).
    pub figures: Vec<PathBuf>,
    /// Cell folders without an `eval.json` (unfinished or failed): left out of the tables and
    /// listed on the page.
    pub incomplete: Vec<PathBuf>,
}

/// The page as it is written: Markdown, the CSV of every table, the figures drawn.
pub(crate) struct Page {
    pub(crate) md: String,
    pub(crate) csv: csv::Writer<Vec<u8>>,
    pub(crate) figures: Vec<PathBuf>,
}

impl Page {
    pub(super) fn new(title: &str) -> Page {
        let md = format!("# {title}\n\nMean ± std over seeds on the test split; **bold** = best per column. MSE is on targets standardised with train statistics; accuracies in %; GW(Kx,Kz) is the mean over modalities of the exact GW between input and embedding kernels of test batches, GW(C*,Kz) the same against the lambda-weighted barycenter C* of the input kernels (what the GW term minimises).\n");
        let mut csv = csv::Writer::from_writer(Vec::new());
        csv.write_record(["dataset", "method", "metric", "mean", "std", "seeds"])
            .expect("in memory");
        Page {
            md,
            csv,
            figures: Vec::new(),
        }
    }

    /// Writes `results.md` and `results.csv` into `out` (atomically).
    pub(super) fn write(self, out: &Path, incomplete: Vec<PathBuf>) -> Result<Written> {
        let md_path = out.join("results.md");
        let csv_path = out.join("results.csv");
        unioma_io::write_atomic(&md_path, self.md.as_bytes())?;
        let bytes = self
            .csv
            .into_inner()
            .map_err(|e| ExperimentError::io(&csv_path, "writing", e))?;
        unioma_io::write_atomic(&csv_path, &bytes)?;
        Ok(Written {
            markdown: md_path,
            csv: csv_path,
            figures: self.figures,
            incomplete,
        })
    }
}
