//! Loop budgets: some software drivers stop every loop of a shader invocation, without an
//! error, once the invocation has taken a fixed number of loop iterations in total. Mesa's
//! lavapipe 22.3 (Debian 12's default) does so after 65,535; Mesa 25.0 has no such limit.
//! A kernel that loops over n points there returns a silently truncated result for large n,
//! so the device's budget is probed once, and kernels check their loop counts against it.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::shader;

use super::pipeline::Kernel;
use super::recorder::{Bind, Recorder, RecorderState};
use super::shader::ShaderSource;
use super::GpuContext;

/// Iterations the budget probe asks for: far above any known budget, and a few milliseconds
/// on a CPU driver.
pub const PROBE_ITERATIONS: u32 = 1 << 20;

/// What the probe's two consecutive loops got of what they asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoopProbe {
    /// Iterations the first loop took.
    pub first: u32,
    /// Iterations the second loop took, after the first.
    pub second: u32,
}

/// Runs the probe kernel: a loop asking for `first` iterations, then one asking for `second`.
pub fn probe_loops(gpu: &GpuContext, first: u32, second: u32) -> Result<LoopProbe> {
    let kernel = gpu
        .pipelines()
        .get::<[u32; 4]>(&shader!("gpu/loop_budget"), "main", &[])?;
    let bound = gpu.upload("loop probe bound", &[first, second])?;
    let count = gpu.storage("loop probe count", 8)?;
    let mut binds = RecorderState::default();
    let mut rec = Recorder::new(gpu, &mut binds, "loop probe");
    let binds = [super::read("bound", &bound), super::write("count", &count)];
    rec.dispatch(&kernel, &[1u32, 0, 0, 0], &binds, [1, 1, 1]);
    rec.submit()?;
    let got: Vec<u32> = gpu.read(&count, 0, 2)?;
    Ok(LoopProbe {
        first: got[0],
        second: got[1],
    })
}

/// The budget a probe reveals: `None` when the loop ran to the end.
pub(crate) fn budget_of(probe: LoopProbe) -> Option<u32> {
    (probe.first < PROBE_ITERATIONS).then_some(probe.first)
}

impl GpuContext {
    /// The most loop iterations one shader invocation may take on this device before the
    /// driver silently ends its loops, or `None` where there is no such limit. Probed on the
    /// first call and cached. In a browser: `None`, unprobed (the probe's readback could not
    /// be waited for; WebGPU implementations do not end loops early).
    pub fn loop_budget(&self) -> Result<Option<u32>> {
        if cfg!(target_arch = "wasm32") {
            return Ok(None);
        }
        if let Some(b) = self.loop_budget_cell().get() {
            return Ok(*b);
        }
        let budget = budget_of(probe_loops(self, PROBE_ITERATIONS, 0)?);
        if let Some(b) = budget {
            log::warn!(
                "{} ({}) ends shader loops after {b} iterations per invocation; large inputs \
                 are refused rather than truncated",
                self.adapter().name,
                self.adapter().driver
            );
        }
        Ok(*self.loop_budget_cell().get_or_init(|| budget))
    }

    /// `Err(TooLarge)` when `kernel`, doing `what`, would take more loop iterations in one
    /// invocation than this device's driver allows.
    pub fn check_loops(&self, kernel: &str, what: &str, iterations: u64) -> Result<()> {
        match self.loop_budget()? {
            Some(budget) if iterations > budget as u64 => Err(Error::TooLarge(format!(
                "kernel `{kernel}` would take {iterations} loop iterations in one invocation \
                 for {what}, but this driver ({}, {}) silently ends every loop of an \
                 invocation after {budget} iterations in total (Mesa lavapipe 22.x); install \
                 Mesa 25 (Debian 12: mesa-vulkan-drivers from bookworm-backports) or use \
                 fewer points",
                self.adapter().name,
                self.adapter().driver
            ))),
            _ => Ok(()),
        }
    }
}

/// Binding of the meter that [`measure_loops`] adds to a shader.
const METER_BINDING: u32 = 60;

/// A dispatch whose loops [`measure_loops`] counts.
pub struct Metered<'a> {
    /// The shader.
    pub src: &'a ShaderSource,
    /// Its entry point.
    pub entry: &'a str,
    /// Its specialisation.
    pub consts: &'a [(&'a str, u32)],
    /// Words of the uniform block.
    pub params: &'a [u32],
    /// Bytes of every storage buffer (zeroed, but those in `inputs`).
    pub buffer_bytes: u64,
    /// Storage buffers that start with these words.
    pub inputs: &'a [(&'a str, &'a [u32])],
    /// Workgroups dispatched.
    pub groups: [u32; 3],
}

/// Measures how many loop iterations the worst invocation of `m.entry` takes, on a device
/// with a loop budget: the entry point is wrapped so that, after its own work, every
/// invocation runs a loop to the end of the budget, and the smallest remainder is what the
/// worst invocation left. For calibrating the loop models of kernels (tests and tools).
pub fn measure_loops(gpu: &GpuContext, m: &Metered) -> Result<u32> {
    let Metered {
        src,
        entry,
        consts,
        params,
        buffer_bytes,
        inputs,
        groups,
    } = *m;
    let Some(budget) = gpu.loop_budget()? else {
        return Err(Error::InvalidInput(format!(
            "measuring loops needs a driver with a loop budget; {} has none",
            gpu.adapter().name
        )));
    };
    let text = super::shader::specialize(src, consts)?;
    let text = with_meter(&text, entry).ok_or_else(|| Error::Shader {
        file: src.file.into(),
        line: 0,
        column: 0,
        message: format!("cannot find entry point `{entry}` to measure"),
    })?;
    let kernel: Arc<Kernel> = Arc::new(gpu.pipelines().build(src.file, &text, entry)?);
    let storage = &kernel.bindings[1..];
    let buffers: Vec<wgpu::Buffer> = storage
        .iter()
        .map(|b| match b.name.as_str() {
            "loop_meter" => gpu.upload("loop meter", &[u32::MAX, u32::MAX]),
            name => {
                let b = gpu.storage(name, buffer_bytes)?;
                if let Some((_, words)) = inputs.iter().find(|(n, _)| *n == name) {
                    gpu.write(&b, 0, words);
                }
                Ok(b)
            }
        })
        .collect::<Result<_>>()?;
    let binds: Vec<Bind> = storage
        .iter()
        .zip(&buffers)
        .map(|(b, buf)| match b.writes {
            true => super::write(&b.name, buf),
            false => super::read(&b.name, buf),
        })
        .collect();
    let mut block = vec![0u8; kernel.params_size as usize];
    let given: &[u8] = bytemuck::cast_slice(params);
    let n = given.len().min(block.len());
    block[..n].copy_from_slice(&given[..n]);
    let mut cache = RecorderState::default();
    let mut rec = Recorder::new(gpu, &mut cache, "measure loops");
    rec.dispatch_bytes(&kernel, &block, &binds, super::Grid::Groups(groups));
    rec.submit()?;
    let meter = &buffers[storage
        .iter()
        .position(|b| b.name == "loop_meter")
        .expect("meter")];
    let remainder: Vec<u32> = gpu.read(meter, 1, 1)?;
    Ok(budget.saturating_sub(remainder[0]))
}

/// `text` with `entry` renamed to a plain function and a new entry point of the same name
/// and attributes that calls it and then counts what is left of the budget into the meter.
fn with_meter(text: &str, entry: &str) -> Option<String> {
    let sig = format!("fn {entry}(");
    let at = text.find(&sig)?;
    let attrs_at = text[..at].rfind("@compute")?;
    let attrs = &text[attrs_at..at];
    let open = at + sig.len();
    let mut depth = 0i32;
    let close = open
        + text[open..].find(|c: char| {
            depth += match c {
                '(' => 1,
                ')' => -1,
                _ => 0,
            };
            depth < 0
        })?;
    let params = &text[open..close];
    // `@builtin(x) name: type` -> `name: type`, and the names for the call.
    let mut plain = Vec::new();
    let mut names = Vec::new();
    for p in params.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let decl = match p.rfind(')') {
            Some(i) if p.starts_with('@') => p[i + 1..].trim(),
            _ => p,
        };
        names.push(decl.split(':').next()?.trim().to_string());
        plain.push(decl.to_string());
    }
    let body_name = format!("{entry}_measured");
    let mut out = String::with_capacity(text.len() + 512);
    out.push_str(&text[..attrs_at]);
    out.push_str(&format!("fn {body_name}({})", plain.join(", ")));
    out.push_str(&text[close + 1..]);
    out.push_str(&format!(
        "\n@group(0) @binding({METER_BINDING}) var<storage, read_write> loop_meter: \
         array<atomic<u32>, 2>;\n\
         {attrs}fn {entry}({params}) {{\n\
         \x20   {body_name}({});\n\
         \x20   var left = 0u;\n\
         \x20   let bound = atomicLoad(&loop_meter[0]);\n\
         \x20   for (var i = 0u; i < bound; i++) {{\n\
         \x20       left += 1u;\n\
         \x20   }}\n\
         \x20   atomicMin(&loop_meter[1], left);\n\
         }}\n",
        names.join(", ")
    ));
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budget_is_what_a_short_loop_got() {
        let full = LoopProbe {
            first: PROBE_ITERATIONS,
            second: 0,
        };
        assert_eq!(budget_of(full), None);
        let cut = LoopProbe {
            first: 65_535,
            second: 0,
        };
        assert_eq!(budget_of(cut), Some(65_535));
    }

    #[test]
    fn meter_wraps_the_entry_point() {
        let src = "@group(0) @binding(0) var<uniform> p: vec4<u32>;\n\
                   @compute @workgroup_size(64)\n\
                   fn main(@builtin(global_invocation_id) gid: vec3<u32>, \
                   @builtin(local_invocation_index) lid: u32) {\n\
                   if (gid.x > p.x) { return; }\n}\n";
        let out = with_meter(src, "main").unwrap();
        assert!(out.contains("fn main_measured(gid: vec3<u32>, lid: u32)"));
        assert!(out.contains("main_measured(gid, lid);"));
        super::super::shader::validate("meter.wgsl", &out).unwrap();
    }
}
