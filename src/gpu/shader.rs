//! WGSL sources: compiled into the binary, specialised, checked by naga.

use crate::error::{Error, Result};

include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

/// A shader of `shaders/`, composed at build time (its `#import shared/...` lines resolved)
/// and compiled into the binary.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ShaderSource {
    /// Path relative to the crate root, used in error messages (`shaders/matcher/linear.wgsl`).
    pub file: &'static str,
    /// The composed WGSL text.
    pub text: &'static str,
}

impl ShaderSource {
    /// The shader `shaders/{name}.wgsl` (`"linear"`, `"disk/conv"`), if there is one.
    pub fn named(name: &str) -> Option<Self> {
        SHADERS
            .iter()
            .find(|(n, _, _)| *n == name)
            .map(|(_, file, text)| Self { file, text })
    }

    /// Names of every shader, for tools and tests.
    pub fn names() -> impl Iterator<Item = &'static str> {
        SHADERS.iter().map(|(n, _, _)| *n)
    }
}

/// `shader!("matcher/linear")` is the [`ShaderSource`] of `shaders/matcher/linear.wgsl`.
#[macro_export]
macro_rules! shader {
    ($name:literal) => {
        $crate::gpu::ShaderSource::named($name).expect(concat!(
            "no shaders/",
            $name,
            ".wgsl in the build"
        ))
    };
}

/// Replaces the value of `const NAME: u32 = ...;` declarations.
///
/// Shader files stay valid WGSL on their own (their consts carry defaults), while the host can
/// choose tile sizes per adapter. Array sizes must be constant in WGSL, which rules out
/// pipeline-overridable constants for register tiles.
pub fn specialize(src: &ShaderSource, consts: &[(&str, u32)]) -> Result<String> {
    super::compose::specialize_text(src.text, consts).map_err(|message| Error::Shader {
        file: src.file.into(),
        line: 0,
        column: 0,
        message,
    })
}

/// Parses and validates WGSL with naga, mapping errors to the file and line.
pub fn validate(file: &str, text: &str) -> Result<(naga::Module, naga::valid::ModuleInfo)> {
    let error = |location: Option<naga::SourceLocation>, message: String| {
        let (line, column) = location.map_or((0, 0), |l| (l.line_number, l.line_position));
        Error::Shader {
            file: file.into(),
            line,
            column,
            message,
        }
    };
    let module = naga::front::wgsl::parse_str(text)
        .map_err(|e| error(e.location(text), e.emit_to_string_with_path(text, file)))?;
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| error(e.location(text), e.emit_to_string_with_path(text, file)))?;
    Ok((module, info))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SRC: ShaderSource = ShaderSource {
        file: "shaders/test.wgsl",
        text: "const TM: u32 = 4u;\n@compute @workgroup_size(1) fn main() {}\n",
    };

    #[test]
    fn every_shader_is_in_the_build() {
        assert!(ShaderSource::named("matcher/linear").is_some());
        assert!(ShaderSource::named("extract/disk/conv").is_some());
        assert!(
            ShaderSource::named("shared/math").is_none(),
            "imports are not shaders"
        );
        assert_eq!(
            ShaderSource::named("matcher/compact").unwrap().file,
            "shaders/matcher/compact.wgsl"
        );
    }

    #[test]
    fn specialize_replaces_and_reports_missing() {
        let s = specialize(&SRC, &[("TM", 8)]).unwrap();
        assert!(s.contains("const TM: u32 = 8u;"));
        assert!(specialize(&SRC, &[("TN", 8)]).is_err());
    }

    #[test]
    fn validation_error_names_file_and_line() {
        let bad = "const A: u32 = 1u;\nfn f() -> u32 { return B; }\n";
        match validate("shaders/bad.wgsl", bad) {
            Err(Error::Shader { file, line, .. }) => {
                assert_eq!(file, "shaders/bad.wgsl");
                assert_eq!(line, 2);
            }
            other => panic!("expected a shader error, got {other:?}"),
        }
    }
}
