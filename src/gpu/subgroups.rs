//! Whether a kernel may reduce over subgroup lanes (`shaders/gpu/subgroup_probe.wgsl`):
//! subgroup sizes are whatever the device picks (4 to 128, per dispatch on some), so the
//! kernels that use shuffles ask here first and keep a workgroup-memory path.

use crate::error::Result;

use super::{write, GpuContext, Recorder, RecorderState};

impl GpuContext {
    /// Whether XOR shuffles over `lanes` aligned invocations (a power of two, at most 128)
    /// work on this device as the kernels number them (subgroup_id · subgroup_size +
    /// subgroup_invocation_id): the device has `SUBGROUP`, its adapter's smallest subgroup is
    /// at least `lanes` wide, and a probe dispatch confirms the numbering and the shuffles.
    /// Probed once per `lanes` and cached.
    pub fn subgroup_shuffles(&self, lanes: u32) -> Result<bool> {
        assert!(
            lanes.is_power_of_two() && lanes <= 128,
            "lanes: a power of two"
        );
        // In a browser the probe's readback could not be waited for: no shuffles there.
        if !self.features().contains(wgpu::Features::SUBGROUP)
            || self.adapter().subgroup_min_size < lanes
            || cfg!(target_arch = "wasm32")
        {
            return Ok(false);
        }
        let cell = self.subgroups_cell();
        if let Some(&(_, ok)) = cell
            .lock()
            .expect("subgroup probe")
            .iter()
            .find(|p| p.0 == lanes)
        {
            return Ok(ok);
        }
        let ok = probe(self, lanes)?;
        if !ok {
            log::warn!(
                "{}: subgroup shuffles over {lanes} lanes do not reach the invocations expected; \
                 reductions go through workgroup memory",
                self.adapter().name
            );
        }
        cell.lock().expect("subgroup probe").push((lanes, ok));
        Ok(ok)
    }
}

fn probe(gpu: &GpuContext, lanes: u32) -> Result<bool> {
    let kernel =
        gpu.pipelines()
            .get::<[u32; 4]>(&crate::shader!("gpu/subgroup_probe"), "main", &[])?;
    let seen = gpu.storage("subgroup probe: seen", 256 * 4)?;
    let wrong = gpu.storage("subgroup probe: wrong", 16)?;
    let mut state = RecorderState::default();
    let mut rec = Recorder::new(gpu, &mut state, "subgroup probe");
    let binds = [write("seen", &seen), write("wrong", &wrong)];
    rec.dispatch(&kernel, &[lanes, 0, 0, 0], &binds, [1, 1, 1]);
    rec.submit()?;
    let seen: Vec<u32> = gpu.read(&seen, 0, 256)?;
    let wrong: Vec<u32> = gpu.read(&wrong, 0, 4)?;
    Ok(seen.iter().all(|&s| s == 1) && wrong.iter().all(|&w| w == 0))
}
