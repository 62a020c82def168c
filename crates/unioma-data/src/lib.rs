//! # unioma-data
//!
//! The project's dataset format and its reader, batches of paired samples, and the built-in
//! planar pushing generator that the main command and the tests use (no Python), and the
//! controlled structural-gap set ([`gap`]: one modality with latent clusters the others lack).
//!
//! A dataset is a folder with `manifest.json` ([`Manifest`]: modalities of kind image, series
//! or vector with their shapes; targets of kind regression, class or group; split sizes;
//! provenance) and one safetensors file per split holding one tensor per modality and target.
//! [`Dataset::open`] validates everything: shapes, dtypes, the NaN policy, and that no group
//! (trajectory, object) is in two splits. The format, the generators and the published
//! layouts are described in `docs/dataset.md` in the repository.
//!
//! ```
//! let (manifest, splits) = unioma_data::push::generate(&unioma_data::push::PushConfig { samples: 200, ..Default::default() }).unwrap();
//! let dir = std::env::temp_dir().join(format!("unioma-doc-{}", std::process::id()));
//! unioma_data::write_dataset(&dir, &manifest, &splits).unwrap();
//! let ds = unioma_data::Dataset::open(&dir).unwrap();
//! assert_eq!(ds.load("train").unwrap().n, manifest.splits["train"]);
//! # std::fs::remove_dir_all(&dir).unwrap();
//! ```

// `deny`, not `forbid`: ndarray's `s!` macro allows `unsafe_code` inside its expansion.
#![deny(unsafe_code)]

pub mod batch;
pub mod error;
pub mod gap;
pub mod import;
pub mod manifest;
#[cfg(feature = "hdf5")]
pub mod published;
pub mod push;
pub mod store;

pub use batch::{batches, Batch};
pub use error::{DataError, Result};
pub use manifest::{Manifest, ModalityKind, ModalitySpec, Provenance, TargetKind, TargetSpec};
pub use store::{write_dataset, Dataset, Split, TargetData};
