//! Reading and writing `.npy` arrays with errors that name the file, and atomic writes.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::Path;

use ndarray::{Array, Array1, Array2, Dimension};
use ndarray_npy::{ReadNpyExt, WriteNpyExt};

use crate::error::CliError;

fn open(path: &Path) -> Result<BufReader<File>, CliError> {
    File::open(path)
        .map(BufReader::new)
        .map_err(|e| CliError::Io {
            path: path.to_path_buf(),
            action: "open",
            source: e,
        })
}

/// Reads an array of float64 (or float32, widened) with dimension `D`.
fn read<D: Dimension>(path: &Path, what: &str) -> Result<Array<f64, D>, CliError> {
    use ndarray_npy::ReadNpyError;
    let fail = |e: ReadNpyError| CliError::Npy {
        path: path.to_path_buf(),
        reason: format!("not a {what} of float64/float32 ({e})"),
    };
    // The header's shape against the file's real length and the memory budget, before the
    // reader allocates what the header declares.
    unioma_io::npy::check_npy(path)?;
    // Only a wrong element type moves on to float32: a truncated or corrupt file reports its
    // own error.
    match Array::<f64, D>::read_npy(open(path)?) {
        Ok(a) => Ok(a),
        Err(ReadNpyError::WrongDescriptor(_)) => Array::<f32, D>::read_npy(open(path)?)
            .map(|a| a.mapv(f64::from))
            .map_err(fail),
        Err(e) => Err(fail(e)),
    }
}

/// Reads a 2-D matrix.
pub fn read_matrix(path: &Path) -> Result<Array2<f64>, CliError> {
    read(path, "2-D array")
}

/// Reads an array of any rank.
pub fn read_any(path: &Path) -> Result<ndarray::ArrayD<f64>, CliError> {
    read(path, "float array")
}

/// Reads a 1-D vector.
pub fn read_vector(path: &Path) -> Result<Array1<f64>, CliError> {
    read(path, "1-D array")
}

/// Writes through a temporary file and a rename ([`unioma_io::write_atomic_with`]), so a
/// failed write never destroys the previous result nor leaves a temporary file.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<(), CliError> {
    Ok(unioma_io::write_atomic_with(path, write)?)
}

/// Refuses a computation whose arrays would need more than the memory budget; `what` names
/// the option or files it follows from.
pub fn check_budget(what: impl Into<String>, bytes: u128) -> Result<(), CliError> {
    Ok(unioma_io::budget::check(what, bytes)?)
}

/// The side of a square `.npy` matrix, from its header alone (checked like a read).
pub fn square_side(path: &Path) -> Result<usize, CliError> {
    let h = unioma_io::npy::check_npy(path)?;
    Ok(h.shape.first().copied().unwrap_or(0))
}

/// Writes an array as `.npy`, atomically.
pub fn write_array<D: Dimension>(path: &Path, a: &Array<f64, D>) -> Result<(), CliError> {
    write_atomic(path, |w| a.write_npy(w).map_err(std::io::Error::other))
}

/// The `.npy` bytes of an array, for [`unioma_io::write_atomic_group`].
pub fn npy_bytes<D: Dimension>(path: &Path, a: &Array<f64, D>) -> Result<Vec<u8>, CliError> {
    let mut bytes = Vec::new();
    a.write_npy(&mut bytes).map_err(|e| CliError::Io {
        path: path.to_path_buf(),
        action: "encode",
        source: std::io::Error::other(e),
    })?;
    Ok(bytes)
}

/// Refuses `count` square float64 arrays of side `n` (what a solve of size `n` holds: inputs,
/// plan, gradients, buffers) when they exceed the memory budget; `what` names the option.
pub fn check_square_arrays(what: &str, n: usize, count: usize) -> Result<(), CliError> {
    let bytes = unioma_io::budget::array_bytes(&[n, n, count], 8);
    unioma_io::budget::check(format!("{what} {n} ({count} arrays of {n} x {n})"), bytes)?;
    Ok(())
}
