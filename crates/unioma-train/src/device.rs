//! The compute device of a run.

use burn::tensor::Device;

/// The default compute device of this build (the first enabled backend feature).
pub fn default_device() -> Device {
    #[cfg(feature = "flex")]
    {
        Device::flex()
    }
    #[cfg(all(not(feature = "flex"), feature = "tch"))]
    {
        Device::default()
    }
    #[cfg(all(not(feature = "flex"), not(feature = "tch"), feature = "wgpu"))]
    {
        Device::wgpu(Default::default())
    }
}
