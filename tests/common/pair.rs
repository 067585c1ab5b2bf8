//! A matcher fixture's two feature sets (`kpts0`, `desc0`, `size0`, and the same for image 1,
//! of `tests/fixtures/*.safetensors`): shared by the native tests, the browser tests, the
//! fixtures bench and the web page's bench.
#![allow(dead_code)]

use lightglue_wgpu::TensorFile;

/// The two images' inputs of a matcher fixture.
pub struct Pair {
    pub kpts: [Vec<[f32; 2]>; 2],
    pub desc: [Vec<f32>; 2],
    pub size: [[f32; 2]; 2],
}

impl Pair {
    /// `kpts0/1`, `desc0/1`, `size0/1` of a fixture.
    pub fn load(f: &TensorFile) -> Self {
        Self::try_load(f).unwrap_or_else(|e| panic!("fixture {}: {e}", f.name()))
    }

    /// [`Pair::load`], or the error of a file without those tensors.
    pub fn try_load(f: &TensorFile) -> lightglue_wgpu::Result<Self> {
        let k = |n: &str| -> lightglue_wgpu::Result<Vec<[f32; 2]>> {
            Ok(f.f32(n)?.data.chunks(2).map(|c| [c[0], c[1]]).collect())
        };
        let s = |n: &str| -> lightglue_wgpu::Result<[f32; 2]> {
            let t = f.f32(n)?.data;
            Ok([t[0], t[1]])
        };
        Ok(Self {
            kpts: [k("kpts0")?, k("kpts1")?],
            desc: [f.f32("desc0")?.data, f.f32("desc1")?.data],
            size: [s("size0")?, s("size1")?],
        })
    }

    /// Image `i`'s features.
    pub fn features(&self, i: usize) -> lightglue_wgpu::Features<'_> {
        self.prefix(i, self.kpts[i].len())
    }

    /// The first `n` points of image `i`.
    pub fn prefix(&self, i: usize, n: usize) -> lightglue_wgpu::Features<'_> {
        let d = self.desc[i].len() / self.kpts[i].len().max(1);
        lightglue_wgpu::Features::new(&self.kpts[i][..n], &self.desc[i][..n * d], self.size[i])
    }
}
