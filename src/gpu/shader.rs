//! WGSL sources: compiled into the binary, specialised, checked by naga.

use crate::error::{Error, Result};

/// A WGSL file compiled into the binary with `include_str!`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ShaderSource {
    /// Path relative to the crate root, used in error messages (`shaders/linear.wgsl`).
    pub file: &'static str,
    /// The WGSL text.
    pub text: &'static str,
}

/// `shader!("linear")` is the [`ShaderSource`] of `shaders/linear.wgsl`.
#[macro_export]
macro_rules! shader {
    ($name:literal) => {
        $crate::gpu::ShaderSource {
            file: concat!("shaders/", $name, ".wgsl"),
            text: include_str!(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/shaders/",
                $name,
                ".wgsl"
            )),
        }
    };
}

/// Replaces the value of `const NAME: u32 = ...;` declarations.
///
/// Shader files stay valid WGSL on their own (their consts carry defaults), while the host can
/// choose tile sizes per adapter. Array sizes must be constant in WGSL, which rules out
/// pipeline-overridable constants for register tiles.
pub fn specialize(src: &ShaderSource, consts: &[(&str, u32)]) -> Result<String> {
    let mut out = String::with_capacity(src.text.len());
    let mut found = vec![false; consts.len()];
    for line in src.text.lines() {
        let trimmed = line.trim_start();
        let mut replaced = false;
        for (i, (name, value)) in consts.iter().enumerate() {
            let prefix = format!("const {name}: u32 =");
            if trimmed.starts_with(&prefix) {
                out.push_str(&format!("{prefix} {value}u;"));
                found[i] = true;
                replaced = true;
                break;
            }
        }
        if !replaced {
            out.push_str(line);
        }
        out.push('\n');
    }
    if let Some(i) = found.iter().position(|f| !f) {
        return Err(Error::Shader {
            file: src.file.into(),
            line: 0,
            column: 0,
            message: format!("no `const {}: u32 = ...;` to specialise", consts[i].0),
        });
    }
    Ok(out)
}

/// Parses and validates WGSL with naga, mapping errors to the file and line.
pub fn validate(file: &str, text: &str) -> Result<(naga::Module, naga::valid::ModuleInfo)> {
    let module = naga::front::wgsl::parse_str(text).map_err(|e| {
        let (line, column) = e
            .location(text)
            .map(|l| (l.line_number, l.line_position))
            .unwrap_or((0, 0));
        Error::Shader {
            file: file.into(),
            line,
            column,
            message: e.emit_to_string_with_path(text, file),
        }
    })?;
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| {
        let (line, column) = e
            .location(text)
            .map(|l| (l.line_number, l.line_position))
            .unwrap_or((0, 0));
        Error::Shader {
            file: file.into(),
            line,
            column,
            message: e.emit_to_string_with_path(text, file),
        }
    })?;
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
