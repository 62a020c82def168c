//! The compute device of a run, chosen at run time by `optim.device`.
//!
//! One binary carries every backend it was built with (burn's dispatch backend): `cpu` (burn's
//! flex backend, always built), `wgpu` (cargo feature `wgpu` of this crate, `gpu` of the CLI:
//! Vulkan, Metal or DX12, including Mesa's software Vulkan device lavapipe) and `cuda` (cargo
//! feature `cuda`). Opening a device this binary lacks, or one the machine lacks, is a
//! [`TrainError::Device`] naming what is missing, before any run file is written.
//!
//! burn puts a few tensors on `Device::default()` without asking (the AdamW moments of a loaded
//! checkpoint, moved to the parameters' device at the next step), and in a build with a GPU
//! backend that default is the GPU. A program that resumes CPU runs in such a build on a machine
//! without a GPU driver sets `BURN_DEVICE=flex` before it starts any thread, as the `unioma`
//! binary does; this library never changes the environment.
//!
//! ```
//! use unioma_train::config::ComputeDevice;
//! let device = unioma_train::device::open(ComputeDevice::Cpu).unwrap();
//! let t = burn::tensor::Tensor::<1>::from_floats([1.0, 2.0], &device);
//! assert_eq!(t.sum().into_scalar::<f32>(), 3.0);
//! ```

use burn::tensor::Device;

use crate::config::ComputeDevice;
use crate::error::{Result, TrainError};

/// The device `choice` names, initialised and checked (a GPU runtime comes up once per process
/// and is shared by every trainer after that).
pub fn open(choice: ComputeDevice) -> Result<Device> {
    let device = match choice {
        ComputeDevice::Cpu => cpu(),
        ComputeDevice::Libtorch => libtorch(),
        ComputeDevice::Wgpu => wgpu(),
        ComputeDevice::Cuda => cuda(),
    }?;
    Ok(device)
}

/// The device the tests of this workspace run on: `UNIOMA_TEST_DEVICE` (a device's config
/// spelling), else `cpu`. Only tests read it; a run's device is its config's `optim.device`.
pub fn test_choice() -> ComputeDevice {
    match std::env::var("UNIOMA_TEST_DEVICE").as_deref() {
        Ok("wgpu") => ComputeDevice::Wgpu,
        Ok("cuda") => ComputeDevice::Cuda,
        Ok("libtorch") => ComputeDevice::Libtorch,
        Ok("cpu") | Ok("") | Err(_) => ComputeDevice::Cpu,
        Ok(other) => {
            panic!("UNIOMA_TEST_DEVICE={other}: expected cpu, libtorch, wgpu or cuda")
        }
    }
}

/// [`open`] on [`test_choice`], for tests: panics with the device error, since a test
/// machine without its configured device is a broken test setup.
pub fn test_device() -> Device {
    open(test_choice()).unwrap_or_else(|e| panic!("{e}"))
}

#[cfg(not(all(feature = "wgpu", feature = "cuda", feature = "libtorch")))]
fn missing(choice: ComputeDevice, feature: &str) -> TrainError {
    TrainError::Device {
        device: choice.name().to_string(),
        reason: format!(
            "this binary was built without it; rebuild with `cargo build --release -p unioma-cli --features {feature}`"
        ),
    }
}

fn cpu() -> Result<Device> {
    #[cfg(feature = "flex")]
    {
        Ok(Device::flex())
    }
    #[cfg(not(feature = "flex"))]
    {
        Err(TrainError::Device {
            device: "cpu".into(),
            reason: "this build left out the `flex` feature of unioma-train".into(),
        })
    }
}

fn libtorch() -> Result<Device> {
    #[cfg(feature = "libtorch")]
    {
        static TORCH: Opened = std::sync::OnceLock::new();
        // burn 0.22 marks its tch backend deprecated (in favour of cubecl's CPU backend, which
        // builds LLVM/MLIR); it is still the fastest CPU backend we measured (docs/gpu.md).
        #[allow(deprecated)]
        let init = || Ok(Device::libtorch());
        open_once(&TORCH, "libtorch", init)
    }
    #[cfg(not(feature = "libtorch"))]
    {
        Err(missing(ComputeDevice::Libtorch, "libtorch"))
    }
}

fn wgpu() -> Result<Device> {
    #[cfg(feature = "wgpu")]
    {
        // burn's wgpu runtime can be initialised once per process: keep the outcome.
        static WGPU: Opened = std::sync::OnceLock::new();
        open_once(&WGPU, "wgpu", || {
            Device::wgpu_options().init().map_err(|e| {
                format!("no usable adapter ({e}); install a Vulkan driver (on Debian: apt-get install mesa-vulkan-drivers libvulkan1) or choose optim.device = \"cpu\"")
            })
        })
    }
    #[cfg(not(feature = "wgpu"))]
    {
        Err(missing(ComputeDevice::Wgpu, "gpu"))
    }
}

fn cuda() -> Result<Device> {
    #[cfg(feature = "cuda")]
    {
        static CUDA: Opened = std::sync::OnceLock::new();
        open_once(&CUDA, "cuda", || Ok(Device::cuda(0)))
    }
    #[cfg(not(feature = "cuda"))]
    {
        Err(missing(ComputeDevice::Cuda, "cuda"))
    }
}

/// A runtime's outcome of opening (wgpu, CUDA, libtorch), kept for the process.
#[cfg(any(feature = "wgpu", feature = "cuda", feature = "libtorch"))]
type Opened = std::sync::OnceLock<std::result::Result<Device, String>>;

/// Opens the device `name` once per process (`init`, then [`smoke`]) and returns the kept
/// outcome: the device, or the reason as [`TrainError::Device`].
#[cfg(any(feature = "wgpu", feature = "cuda", feature = "libtorch"))]
fn open_once(
    cell: &'static Opened,
    name: &str,
    init: impl FnOnce() -> std::result::Result<Device, String>,
) -> Result<Device> {
    cell.get_or_init(|| {
        let device = init()?;
        smoke(&device, name)?;
        Ok(device)
    })
    .clone()
    .map_err(|reason| TrainError::Device {
        device: name.into(),
        reason,
    })
}

/// One small computation on `device`, with the graphics or driver stack's panic caught and
/// returned as a reason: lazily initialised runtimes (CUDA) only fail on first use.
#[cfg(any(feature = "wgpu", feature = "cuda", feature = "libtorch"))]
fn smoke(device: &Device, name: &str) -> std::result::Result<(), String> {
    let device = device.clone();
    let out = crate::quiet::catch_quietly(move || {
        let t = burn::tensor::Tensor::<1>::from_floats([1.0, 2.0, 3.0], &device);
        t.sum().into_scalar::<f32>()
    });
    match out {
        Ok(6.0) => Ok(()),
        Ok(s) => Err(format!("{name}: a test sum gave {s} instead of 6")),
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "the runtime panicked".into());
            Err(format!("{name} failed to start: {msg}"))
        }
    }
}
