//! What an extractor keeps between calls: one workspace (the buffers of the last image size
//! and rule, rebuilt when they change), its recorder state, and whether GPU timing is on.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard};

use crate::error::{Error, Result};
use crate::extract::input::Input;
use crate::gpu::{GpuContext, Profiler, RecorderState};

/// An extractor's buffers of one image size and rule.
pub trait WorkspaceBuffers: Send {
    /// Where the image is uploaded.
    fn input(&self) -> &Input;
    /// Bytes of GPU memory held (the large ones).
    fn bytes(&self) -> u64;
}

/// What a workspace is made for: the image's size, its size after resizing and the
/// extractor's rule (the detection's, the network's head); a change of any rebuilds it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Key<R> {
    /// The image's size.
    pub src: (u32, u32),
    /// Its size after resizing.
    pub dst: (u32, u32),
    /// The extractor's rule.
    pub rule: R,
}

/// The buffers of one [`Key`] and the bind groups recorded over them.
pub struct Workspace<R, B> {
    /// What the buffers are made for.
    pub key: Key<R>,
    /// The buffers.
    pub bufs: B,
    /// Bind groups, uniform arena and profiler.
    pub binds: RecorderState,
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

/// The workspace slot of one extractor. `Send + Sync`; calls are serialised by its lock.
pub struct Slot<R, B> {
    ws: Mutex<Option<Workspace<R, B>>>,
    profiling: AtomicBool,
    name: &'static str,
}

impl<R: Copy + PartialEq, B: WorkspaceBuffers> Slot<R, B> {
    /// An empty slot; `name` ("DISK", "ALIKED") goes in errors.
    pub fn new(name: &'static str) -> Self {
        Self {
            ws: Mutex::new(None),
            profiling: AtomicBool::new(false),
            name,
        }
    }

    /// The slot, locked; a panic in another thread while it held the lock is an error.
    pub fn lock(&self) -> Result<MutexGuard<'_, Option<Workspace<R, B>>>> {
        self.ws.lock().map_err(|_| Error::Gpu {
            context: format!("{} workspace", self.name),
            source: "poisoned by a panic in another thread".into(),
        })
    }

    /// The locked slot's workspace for `key` (made anew by `build` when the key changes; the
    /// old buffers go first), profiled when timing is on, with `rgb` uploaded.
    pub fn get<'w>(
        &self,
        slot: &'w mut Option<Workspace<R, B>>,
        gpu: &GpuContext,
        key: Key<R>,
        rgb: &[u8],
        build: impl FnOnce() -> Result<B>,
    ) -> Result<&'w mut Workspace<R, B>> {
        if slot.as_ref().map(|w| w.key) != Some(key) {
            *slot = None;
            *slot = Some(Workspace {
                key,
                bufs: build()?,
                binds: RecorderState::default(),
            });
        }
        let ws = slot.as_mut().expect("workspace");
        // A new workspace starts without a profiler.
        if self.profiling.load(Ordering::Relaxed) && ws.binds.profiler.is_none() {
            ws.binds.profiler = Profiler::new(gpu, 1024);
        }
        ws.bufs.input().upload(gpu, rgb);
        Ok(ws)
    }
}

impl<R: Send, B: WorkspaceBuffers> WorkspaceStats for Slot<R, B> {
    fn set_profiling(&self, on: bool) {
        self.profiling.store(on, Ordering::Relaxed);
        if let Ok(mut ws) = self.ws.lock() {
            if let Some(ws) = ws.as_mut().filter(|_| !on) {
                ws.binds.profiler = None;
            }
        }
    }

    fn profile_ms(&self) -> BTreeMap<&'static str, (f64, u32)> {
        self.ws
            .lock()
            .ok()
            .and_then(|ws| {
                ws.as_ref()
                    .and_then(|w| w.binds.profiler.as_ref().map(|p| p.totals_ms()))
            })
            .unwrap_or_default()
    }

    fn bytes(&self) -> u64 {
        self.ws
            .lock()
            .ok()
            .and_then(|ws| ws.as_ref().map(|w| w.bufs.bytes()))
            .unwrap_or(0)
    }
}
