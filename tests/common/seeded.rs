//! Seeded weights, rebuilt bit for bit from a fixture's recipe (tools/seeded.py has the
//! generator and says why). Include with `#[path = "common/seeded.rs"] mod seeded;`.
#![allow(dead_code)]

use safetensors::tensor::{Dtype, TensorView};

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

fn fnv1a64(s: &str) -> u64 {
    s.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

/// Element `i` of tensor `name`: uniform in `[offset - scale, offset + scale)`.
fn element(h: u64, i: u64, scale: f64, offset: f64) -> f32 {
    let mut z = h.wrapping_add((i + 1).wrapping_mul(GOLDEN));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    let u = (z >> 40) as f64 / f64::from(1u32 << 24);
    ((2.0 * u - 1.0) * scale + offset) as f32
}

/// The seeded tensor of `n` elements.
pub fn tensor(name: &str, n: usize, scale: f64, offset: f64, seed: u64) -> Vec<f32> {
    let h = fnv1a64(name) ^ seed.wrapping_mul(GOLDEN);
    (0..n as u64)
        .map(|i| element(h, i, scale, offset))
        .collect()
}

/// One tensor of a recipe.
pub struct Seeded {
    /// The checkpoint's name for it.
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its values.
    pub data: Vec<f32>,
}

/// The tensors of a recipe: the JSON `{"seed": s, "tensors": [[name, shape, scale, offset],
/// ...]}` that tools/seeded.py's `recipe_json` writes into a fixture's metadata.
pub fn from_recipe(json: &str) -> Vec<Seeded> {
    let v: serde_json::Value = serde_json::from_str(json).expect("a seeded-weights recipe");
    let seed = v["seed"].as_u64().expect("recipe seed");
    v["tensors"]
        .as_array()
        .expect("recipe tensors")
        .iter()
        .map(|t| {
            let name = t[0].as_str().unwrap().to_string();
            let shape: Vec<usize> = t[1]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_u64().unwrap() as usize)
                .collect();
            let n = shape.iter().product();
            let data = tensor(
                &name,
                n,
                t[2].as_f64().unwrap(),
                t[3].as_f64().unwrap(),
                seed,
            );
            Seeded { name, shape, data }
        })
        .collect()
}

/// The recipe's tensors as a safetensors file (what `Weights::from_bytes` and the
/// extractors' loaders read), with `metadata` in its header.
pub fn safetensors(json: &str, metadata: &[(&str, &str)]) -> Vec<u8> {
    let tensors = from_recipe(json);
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|t| {
            let view = TensorView::new(Dtype::F32, t.shape.clone(), bytemuck::cast_slice(&t.data))
                .unwrap();
            (t.name.clone(), view)
        })
        .collect();
    let meta = metadata
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    safetensors::serialize(views, Some(meta)).unwrap()
}

#[test]
fn the_generator_matches_tools_seeded_py() {
    // python3 tools/seeded.py
    let t = tensor("posenc.Wr.weight", 4, 1.0, 0.0, 7);
    assert_eq!(t, [0.740_685_8, -0.843_135_6, 0.614_275_8, -0.685_591_46]);
}
