//! Panics of dependencies caught without their message reaching the user: burn's record
//! loaders and device runtimes panic on input they refuse, and the caller turns the caught
//! panic into a typed error of its own.
//!
//! The panic hook is process-wide, so it is replaced once by one that stays silent while the
//! current thread is inside [`catch_quietly`] and defers to the previous hook otherwise:
//! other threads' panics (real bugs) are still reported.

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Once;

thread_local! {
    static QUIET: Cell<u32> = const { Cell::new(0) };
}

static HOOK: Once = Once::new();

/// Runs `f`, catching a panic without printing it; the panic's payload comes back as `Err`.
pub fn catch_quietly<R>(f: impl FnOnce() -> R) -> std::thread::Result<R> {
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if QUIET.with(Cell::get) == 0 {
                previous(info);
            }
        }));
    });
    QUIET.with(|q| q.set(q.get() + 1));
    let out = catch_unwind(AssertUnwindSafe(f));
    QUIET.with(|q| q.set(q.get() - 1));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_comes_back_as_its_payload() {
        let r = catch_quietly(|| -> u32 { panic!("record does not fit") });
        let p = r.unwrap_err();
        assert_eq!(p.downcast_ref::<&str>(), Some(&"record does not fit"));
        assert_eq!(catch_quietly(|| 3).unwrap(), 3);
    }
}
