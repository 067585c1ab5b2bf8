//! Opaque handles: what C holds is the address of an object the library keeps alive in a
//! registry until it is freed.
//!
//! Every call looks its handles up there before using them, so a freed, foreign or
//! wrong-kind handle is told apart and refused (`LG_INVALID_INPUT`) instead of being
//! dereferenced, and a double free is refused too. A lookup takes a reference of its own:
//! a handle freed by one thread while another thread's call uses it lives until that call
//! returns. (A freed handle whose address a new object of the same kind took later is that
//! new object: the registry cannot tell those apart.)

use std::any::Any;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

use crate::status::{Failure, Outcome};

/// An object C holds a handle to.
pub trait Handle: Any + Send + Sync {
    /// Its name in the header, for messages (`LgMatcher`).
    const KIND: &'static str;
}

type Live = HashMap<usize, (&'static str, Arc<dyn Any + Send + Sync>)>;

fn live() -> MutexGuard<'static, Live> {
    static LIVE: OnceLock<Mutex<Live>> = OnceLock::new();
    // A panic while the lock was held (there is none inside) leaves the map consistent.
    LIVE.get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|p| p.into_inner())
}

/// Registers `object`; its handle for C.
pub fn publish<T: Handle>(object: T) -> *mut T {
    let object = Arc::new(object);
    let address = Arc::as_ptr(&object) as usize;
    live().insert(address, (T::KIND, object));
    address as *mut T
}

/// The object behind `handle` (the argument `what` in messages), if it is a live `T`.
pub fn get<T: Handle>(handle: *const T, what: &str) -> Outcome<Arc<T>> {
    if handle.is_null() {
        return Err(Failure::invalid(format!("{what}: NULL {}", T::KIND)));
    }
    let found = live().get(&(handle as usize)).cloned();
    match found {
        None => Err(Failure::invalid(format!(
            "{what}: not a live {} (freed already, or not made by lightglue)",
            T::KIND
        ))),
        Some((kind, object)) => object.downcast::<T>().map_err(|_| {
            Failure::invalid(format!(
                "{what}: an {kind} where an {} is expected",
                T::KIND
            ))
        }),
    }
}

/// Unregisters `handle` (dropped once no call uses it any more); NULL is nothing to free.
pub fn release<T: Handle>(handle: *mut T, what: &str) -> Outcome {
    if handle.is_null() {
        return Ok(());
    }
    get(handle, what)?;
    live().remove(&(handle as usize));
    Ok(())
}

/// Writes `value` through the out-pointer `out` (the argument `what` in messages).
///
/// # Safety
/// `out` is NULL (refused) or valid for a write of `T`.
pub unsafe fn write_out<T>(out: *mut T, value: T, what: &str) -> Outcome {
    if out.is_null() {
        return Err(Failure::invalid(format!("{what}: NULL out-pointer")));
    }
    out.write(value);
    Ok(())
}

/// Handles made and not yet freed, of every kind.
pub fn count() -> usize {
    live().len()
}
