//! The five released LightGlue models by the names of the official code's `features` table
//! (`LightGlue(features="sift")`), and which one a set of features takes.

use crate::error::{Error, Result};
use crate::extract::ExtractorKind;
use crate::weights::pretrained::Pretrained;

/// `(name, weights)` of every released LightGlue, in the official table's order.
pub const RELEASED: [(&str, Pretrained); 5] = [
    ("superpoint", Pretrained::SuperPointLightGlue),
    ("disk", Pretrained::DiskLightGlue),
    ("aliked", Pretrained::AlikedLightGlue),
    ("sift", Pretrained::SiftLightGlue),
    ("doghardnet", Pretrained::DogHardNetLightGlue),
];

/// The released LightGlue for `features`: one of [`RELEASED`]'s names, or an extractor's
/// name ([`ExtractorKind`]: `aliked-n16` takes `aliked`'s), any case.
pub fn for_features(features: &str) -> Result<Pretrained> {
    let lower = features.to_ascii_lowercase();
    if let Some((_, p)) = RELEASED.iter().find(|(n, _)| *n == lower) {
        return Ok(*p);
    }
    match lower.parse::<ExtractorKind>() {
        Ok(kind) => Ok(kind.matcher_weights()),
        Err(_) => Err(Error::InvalidInput(format!(
            "no released LightGlue for features {features:?}; one of {}",
            RELEASED.map(|(n, _)| n).join(", ")
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_extractors_give_their_lightglue() {
        assert_eq!(for_features("SIFT").unwrap(), Pretrained::SiftLightGlue);
        assert_eq!(
            for_features("aliked-n32").unwrap(),
            Pretrained::AlikedLightGlue
        );
        assert_eq!(
            for_features("doghardnet").unwrap(),
            Pretrained::DogHardNetLightGlue
        );
        let e = for_features("orb").unwrap_err().to_string();
        assert!(
            e.contains("\"orb\"") && e.contains("superpoint, disk, aliked, sift, doghardnet"),
            "{e}"
        );
    }
}
