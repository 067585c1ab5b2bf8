//! What an extractor keeps between calls: one workspace (the buffers of the last image size
//! and rule, rebuilt when they change), its recorder state, and whether GPU timing is on.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard};

use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Profiler, RecorderState};

/// A workspace's recorder state and size.
pub trait Scratch {
    /// Its recorder state (bind groups, uniform arena, profiler).
    fn binds(&mut self) -> &mut RecorderState;
    /// Its recorder state, to read.
    fn binds_ref(&self) -> &RecorderState;
    /// Bytes of GPU memory held.
    fn bytes(&self) -> u64;
}

/// What every extractor's workspace reports, for [`crate::extract::Extractor`]'s provided
/// methods: GPU timing per stage, and its size.
pub trait WorkspaceStats: Send + Sync {
    /// Turns GPU timing per stage on or off.
    fn set_profiling(&self, on: bool);
    /// GPU milliseconds and pass counts per stage; empty when off.
    fn profile_ms(&self) -> BTreeMap<&'static str, (f64, u32)>;
    /// Bytes of GPU memory the workspace holds (0 before the first image).
    fn bytes(&self) -> u64;
}

impl<W: Scratch + Send> WorkspaceStats for Slot<W> {
    fn set_profiling(&self, on: bool) {
        Slot::set_profiling(self, on)
    }

    fn profile_ms(&self) -> BTreeMap<&'static str, (f64, u32)> {
        Slot::profile_ms(self)
    }

    fn bytes(&self) -> u64 {
        Slot::bytes(self)
    }
}

/// The workspace slot of one extractor. `Send + Sync`; calls are serialised by its lock.
pub struct Slot<W> {
    ws: Mutex<Option<W>>,
    profiling: AtomicBool,
    name: &'static str,
}

impl<W: Scratch> Slot<W> {
    /// An empty slot; `name` ("DISK", "ALIKED") goes in errors.
    pub fn new(name: &'static str) -> Self {
        Self {
            ws: Mutex::new(None),
            profiling: AtomicBool::new(false),
            name,
        }
    }

    /// The slot, locked; a panic in another thread while it held the lock is an error.
    pub fn lock(&self) -> Result<MutexGuard<'_, Option<W>>> {
        self.ws.lock().map_err(|_| Error::Gpu {
            context: format!("{} workspace", self.name),
            source: "poisoned by a panic in another thread".into(),
        })
    }

    /// Gives `ws` a profiler when timing is on (a new workspace starts without one).
    pub fn profile(&self, gpu: &GpuContext, ws: &mut W) {
        if self.profiling.load(Ordering::Relaxed) && ws.binds().profiler.is_none() {
            ws.binds().profiler = Profiler::new(gpu, 1024);
        }
    }

    /// Turns GPU timing per stage on or off.
    pub fn set_profiling(&self, on: bool) {
        self.profiling.store(on, Ordering::Relaxed);
        if let Ok(mut ws) = self.ws.lock() {
            if let Some(ws) = ws.as_mut().filter(|_| !on) {
                ws.binds().profiler = None;
            }
        }
    }

    /// GPU milliseconds and pass counts per stage; empty when off.
    pub fn profile_ms(&self) -> BTreeMap<&'static str, (f64, u32)> {
        self.ws
            .lock()
            .ok()
            .and_then(|ws| {
                ws.as_ref()
                    .and_then(|w| w.binds_ref().profiler.as_ref().map(|p| p.totals_ms()))
            })
            .unwrap_or_default()
    }

    /// Bytes the workspace holds (0 before the first image).
    pub fn bytes(&self) -> u64 {
        self.ws
            .lock()
            .ok()
            .and_then(|ws| ws.as_ref().map(|w| w.bytes()))
            .unwrap_or(0)
    }
}
