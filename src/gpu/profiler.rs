//! GPU time per stage from timestamp queries (when the device has TIMESTAMP_QUERY).

use std::collections::BTreeMap;

use crate::error::Result;

use super::{GpuContext, Readback};

/// Accumulates GPU time per stage label over the passes recorded while it is enabled.
pub struct Profiler {
    set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    staging: Readback,
    capacity: u32,
    used: u32,
    labels: Vec<&'static str>,
    period_ns: f64,
    totals: BTreeMap<&'static str, (f64, u32)>,
}

impl Profiler {
    /// A profiler for up to `passes` passes per submission; `None` without TIMESTAMP_QUERY.
    pub fn new(gpu: &GpuContext, passes: u32) -> Option<Self> {
        if !gpu.has_timestamps() {
            return None;
        }
        let capacity = (2 * passes).min(wgpu::QUERY_SET_MAX_QUERIES);
        let bytes = capacity as u64 * 8;
        let set = gpu.device().create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("profiler"),
            ty: wgpu::QueryType::Timestamp,
            count: capacity,
        });
        let resolve = gpu.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some("profiler resolve"),
            size: bytes,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        Some(Self {
            set,
            resolve,
            staging: Readback::new(gpu, "profiler staging", bytes),
            capacity,
            used: 0,
            labels: Vec::new(),
            period_ns: gpu.queue().get_timestamp_period() as f64,
            totals: BTreeMap::new(),
        })
    }

    /// Timestamp writes for the next pass, labelled `stage`; `None` once full.
    pub(crate) fn next_pass(
        &mut self,
        stage: &'static str,
    ) -> Option<wgpu::ComputePassTimestampWrites<'_>> {
        if self.used + 2 > self.capacity {
            return None;
        }
        let i = self.used;
        self.used += 2;
        self.labels.push(stage);
        Some(wgpu::ComputePassTimestampWrites {
            query_set: &self.set,
            beginning_of_pass_write_index: Some(i),
            end_of_pass_write_index: Some(i + 1),
        })
    }

    pub(crate) fn resolve(&self, enc: &mut wgpu::CommandEncoder) {
        if self.used > 0 {
            enc.resolve_query_set(&self.set, 0..self.used, &self.resolve, 0);
            enc.copy_buffer_to_buffer(
                &self.resolve,
                0,
                self.staging.staging(),
                0,
                self.used as u64 * 8,
            );
        }
    }

    /// Reads the timestamps of the last submission (blocking) into the totals.
    pub(crate) fn collect(&mut self, gpu: &GpuContext) -> Result<()> {
        if self.used == 0 {
            return Ok(());
        }
        let ticks: Vec<u64> = self.staging.wait(gpu)?;
        for (k, label) in self.labels.drain(..).enumerate() {
            let dt = ticks[2 * k + 1].saturating_sub(ticks[2 * k]) as f64 * self.period_ns;
            let e = self.totals.entry(label).or_insert((0.0, 0));
            e.0 += dt;
            e.1 += 1;
        }
        self.used = 0;
        Ok(())
    }

    /// Milliseconds and pass count per stage since the last reset.
    pub fn totals_ms(&self) -> BTreeMap<&'static str, (f64, u32)> {
        self.totals
            .iter()
            .map(|(k, (ns, c))| (*k, (ns / 1e6, *c)))
            .collect()
    }

    /// Forgets the totals.
    pub fn reset(&mut self) {
        self.totals.clear();
    }
}
