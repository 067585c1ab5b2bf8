//! Counts that live on the GPU (`shaders/gpu/counts.wgsl`), in slots, with the indirect dispatch
//! sizes that follow from them: work whose size a kernel has just computed can be recorded
//! and submitted before the host reads that size back.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::Result;

use super::recorder::{read, write, Grid, Recorder};
use super::{GpuContext, Kernel, STORAGE};

/// Counts per slot.
pub const ENTRIES: usize = 2;

/// `of` of a rule that takes the largest of a slot's counts.
const LARGEST: u32 = u32::MAX;

/// A dispatch size that follows a count: `groups` with `groups[axis]` replaced by
/// ⌈count / per_group⌉. Mirrors `Rule` in `shaders/gpu/counts.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct GridRule {
    groups: [u32; 3],
    axis: u32,
    per_group: u32,
    entry: u32,
}

impl GridRule {
    /// Workgroups along `axis` for the largest of the counts, `groups` on the other axes.
    pub const fn largest(groups: [u32; 3], axis: u32, per_group: u32) -> Self {
        Self {
            groups,
            axis,
            per_group,
            entry: LARGEST,
        }
    }

    /// Workgroups along `axis` for count `entry`, `groups` on the other axes.
    pub const fn of(entry: u32, groups: [u32; 3], axis: u32, per_group: u32) -> Self {
        Self {
            groups,
            axis,
            per_group,
            entry,
        }
    }

    /// The workgroups for these counts (what the GPU computes).
    pub fn groups(&self, counts: [u32; ENTRIES]) -> [u32; 3] {
        let count = match self.entry as usize {
            i if i < ENTRIES => counts[i],
            _ => counts.into_iter().max().unwrap_or(0),
        };
        let mut g = self.groups;
        g[self.axis as usize] = count.div_ceil(self.per_group);
        g
    }
}

/// Mirrors `Params` in `shaders/gpu/counts.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    slot: u32,
    source: u32,
    rules: u32,
    clear: u32,
    src_stride: u32,
    src_offset: u32,
    _pad: [u32; 2],
    how: [u32; 4],
    value: [u32; 4],
}

/// Where entry `i` of a slot comes from in [`GpuCounts::update`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// Unchanged from the slot it is updated from.
    Keep,
    /// This value, from the host.
    Host(u32),
    /// Word `offset + i · stride` of a buffer another kernel counted into.
    Counted,
}

/// A counter buffer read by [`GpuCounts::update`] for entries of [`Source::Counted`]: entry `i`
/// is at word `offset + i · stride`; the first `clear` words are zeroed after reading.
pub struct Counter<'a> {
    /// The buffer.
    pub buffer: &'a wgpu::Buffer,
    /// Words between entries.
    pub stride: u32,
    /// Word of entry 0.
    pub offset: u32,
    /// Words zeroed after reading (at most 16).
    pub clear: u32,
}

/// Counts in slots on the GPU, and the indirect arguments of a fixed set of rules per slot.
pub struct GpuCounts {
    counts: wgpu::Buffer,
    args: wgpu::Buffer,
    rules: Vec<GridRule>,
    rules_buffer: wgpu::Buffer,
    kernel: Arc<Kernel>,
    slots: u32,
    /// Bound as the counter when there is none (never read).
    unused: wgpu::Buffer,
}

/// One slot of [`GpuCounts`], as the kernels that read it see it.
#[derive(Clone, Copy)]
pub struct Counts<'a> {
    /// `[slots]` of `vec4<u32>`: entry i of slot s at word 4·s + i.
    pub buffer: &'a wgpu::Buffer,
    /// The slot.
    pub slot: u32,
    /// Upper bounds of the slot's counts, known to the host (checked against the device's
    /// dispatch limits).
    pub most: [u32; ENTRIES],
    args: &'a wgpu::Buffer,
    rules: &'a [GridRule],
}

impl Counts<'_> {
    /// The indirect dispatch of `rule` for this slot. The rule must be one of those the
    /// counts were made with: anything else is a bug of the caller, and panics.
    pub fn grid(&self, rule: GridRule) -> Grid<'_> {
        let k = self
            .rules
            .iter()
            .position(|r| *r == rule)
            .unwrap_or_else(|| panic!("grid rule {rule:?} not registered"));
        Grid::Indirect {
            args: self.args,
            offset: 12 * (self.slot as u64 * self.rules.len() as u64 + k as u64),
            most: rule.groups(self.most),
        }
    }
}

impl GpuCounts {
    /// `slots` slots of counts (all zero) with the arguments of `rules` (at most 64).
    pub fn new(gpu: &GpuContext, rules: Vec<GridRule>, slots: u32) -> Result<Self> {
        assert!(!rules.is_empty() && rules.len() <= 64, "1 to 64 grid rules");
        let args = gpu.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some("counts.args"),
            size: 12 * slots as u64 * rules.len() as u64,
            usage: STORAGE | wgpu::BufferUsages::INDIRECT,
            mapped_at_creation: false,
        });
        Ok(Self {
            counts: gpu.storage("counts.slots", 16 * slots as u64)?,
            args,
            rules_buffer: gpu.upload("counts.rules", &rules)?,
            rules,
            kernel: gpu
                .pipelines()
                .get::<Params>(&crate::shader!("gpu/counts"), "update", &[])?,
            slots,
            unused: gpu.storage("counts.unused", 64)?,
        })
    }

    /// Slot `slot`, whose counts are at most `most`.
    pub fn slot(&self, slot: u32, most: [u32; ENTRIES]) -> Counts<'_> {
        assert!(slot < self.slots, "slot {slot} of {}", self.slots);
        Counts {
            buffer: &self.counts,
            slot,
            most,
            args: &self.args,
            rules: &self.rules,
        }
    }

    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        self.counts.size() + self.args.size() + self.rules_buffer.size() + self.unused.size()
    }

    /// Records: slot `to` = slot `from` with each entry taken from its `how`, and the
    /// arguments of every rule for it. `counter` is read for [`Source::Counted`] entries.
    pub fn update(
        &self,
        rec: &mut Recorder,
        from: u32,
        to: u32,
        how: [Source; ENTRIES],
        counter: Option<&Counter>,
    ) {
        assert!(from < self.slots && to < self.slots);
        let mut params = Params {
            slot: to,
            source: from,
            rules: self.rules.len() as u32,
            clear: 0,
            src_stride: 0,
            src_offset: 0,
            _pad: [0; 2],
            how: [0; 4],
            value: [0; 4],
        };
        for (i, h) in how.iter().enumerate() {
            (params.how[i], params.value[i]) = match *h {
                Source::Keep => (0, 0),
                Source::Host(v) => (1, v),
                Source::Counted => (2, 0),
            };
        }
        let src = match counter {
            Some(c) => {
                assert!(c.clear <= 16, "at most 16 counter words are cleared");
                (params.src_stride, params.src_offset, params.clear) =
                    (c.stride, c.offset, c.clear);
                c.buffer
            }
            None => {
                assert!(
                    !how.contains(&Source::Counted),
                    "counted entries need a counter"
                );
                &self.unused
            }
        };
        let binds = [
            read("rules", &self.rules_buffer),
            write("counts", &self.counts),
            write("src", src),
            write("args", &self.args),
        ];
        rec.dispatch(&self.kernel, &params, &binds, [1, 1, 1]);
    }
}

#[cfg(test)]
mod tests {
    use super::GridRule;

    #[test]
    fn rules_scale_one_axis() {
        let r = GridRule::largest([12, 0, 2], 1, 64);
        assert_eq!(r.groups([130, 65]), [12, 3, 2]);
        assert_eq!(r.groups([0, 0]), [12, 0, 2]);
        let c = GridRule::of(1, [0, 1, 1], 0, 64);
        assert_eq!(c.groups([1000, 65]), [2, 1, 1]);
    }
}
