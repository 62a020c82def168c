//! The process's allocator settings (glibc on Linux; elsewhere the system defaults).

/// Serves blocks up to 32 MiB from the heap and keeps freed memory (up to 1 GiB above the
/// heap's top) for reuse instead of handing it back to the kernel.
///
/// Why: a training step frees and reallocates the same multi-megabyte tensors (conv patches,
/// their gradients) every step. With glibc's defaults many of them were mapped fresh, zeroed by
/// the kernel on first touch and unmapped again: page faults were 25-30 % of the flex Pairwise
/// step (BENCHMARKS.md, "Training step"). What a step uses at its peak stays with the process.
/// Called first thing in `main`, before any thread starts; environment settings of glibc's
/// malloc (`GLIBC_TUNABLES`, `MALLOC_*_`) are left alone.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)]
pub fn keep_freed_memory() {
    let tuned = std::env::vars_os().any(|(k, _)| {
        let k = k.to_string_lossy();
        k == "GLIBC_TUNABLES" || (k.starts_with("MALLOC_") && k.ends_with('_'))
    });
    if tuned {
        return;
    }
    // SAFETY: `mallopt` only sets parameters of the allocator; no other thread exists yet.
    // A refused value (returns 0) leaves glibc's default, which is correct, only slower.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

/// Other platforms: their allocator's defaults.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn keep_freed_memory() {}
