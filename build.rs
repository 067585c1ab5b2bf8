//! Composes every shader under `shaders/` (the `#import shared/...` lines) into `OUT_DIR`,
//! validates it and each variant of `shaders/variants.txt` with naga, and writes the table
//! `ShaderSource::named` reads. A shader error fails the build with its file and line.

use std::fs;
use std::path::{Path, PathBuf};

#[path = "src/gpu/compose.rs"]
mod compose;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    println!("cargo:rerun-if-changed=shaders");
    let mut names = Vec::new();
    collect(&root, &root, &mut names);
    names.sort();
    let variants = compose::parse_variants(
        &fs::read_to_string(root.join("variants.txt")).expect("shaders/variants.txt"),
    )
    .unwrap_or_else(|e| fail(&e));
    let read = |n: &str| fs::read_to_string(root.join(format!("{n}.wgsl"))).ok();
    let mut table = String::from(
        "/// Every shader of `shaders/`, composed: (name, file, text).\n\
         pub(crate) static SHADERS: &[(&str, &str, &str)] = &[\n",
    );
    for name in &names {
        let text = read(name).expect("shader");
        let (composed, map) =
            compose::compose(name, &text, &read).unwrap_or_else(|e| fail(&format!("shaders/{e}")));
        validate(name, &composed, &map);
        for (file, consts) in variants.iter().filter(|(f, _)| f == name) {
            let consts: Vec<(&str, u32)> = consts.iter().map(|(n, v)| (n.as_str(), *v)).collect();
            let text = compose::specialize_text(&composed, &consts)
                .unwrap_or_else(|e| fail(&format!("shaders/{file}.wgsl: {e}")));
            validate(&format!("{name} {consts:?}"), &text, &map);
        }
        let dest = out.join("shaders").join(format!("{name}.wgsl"));
        fs::create_dir_all(dest.parent().expect("parent")).expect("OUT_DIR/shaders");
        fs::write(&dest, &composed).expect("write composed shader");
        table.push_str(&format!(
            "    ({name:?}, \"shaders/{name}.wgsl\", include_str!({:?})),\n",
            dest.display().to_string()
        ));
    }
    table.push_str("];\n");
    fs::write(out.join("shaders.rs"), table).expect("write shaders.rs");
}

/// Shader files below `dir`, as names relative to `shaders/` without `.wgsl`; `shared/`
/// holds pieces for imports, not shaders.
fn collect(root: &Path, dir: &Path, names: &mut Vec<String>) {
    for entry in fs::read_dir(dir).expect("shaders/") {
        let path = entry.expect("entry").path();
        if path.is_dir() {
            if path.file_name().is_some_and(|n| n != "shared") {
                collect(root, &path, names);
            }
        } else if path.extension().is_some_and(|e| e == "wgsl") {
            let rel = path
                .strip_prefix(root)
                .expect("under shaders/")
                .with_extension("");
            names.push(rel.to_string_lossy().replace('\\', "/"));
        }
    }
}

fn validate(what: &str, text: &str, map: &compose::LineMap) {
    let located = |line: usize| {
        map.get(line.saturating_sub(1))
            .map(|(f, l)| format!("shaders/{f}:{l}"))
            .unwrap_or_else(|| format!("{what} (composed line {line})"))
    };
    let module = naga::front::wgsl::parse_str(text).unwrap_or_else(|e| {
        let line = e.location(text).map_or(0, |l| l.line_number as usize);
        fail(&format!("{}: {what}: {}", located(line), e.message()))
    });
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .unwrap_or_else(|e| {
        let line = e.location(text).map_or(0, |l| l.line_number as usize);
        fail(&format!(
            "{}: {what}: {}",
            located(line),
            e.emit_to_string(text).replace('\n', " ")
        ))
    });
}

fn fail(message: &str) -> ! {
    // cargo shows a build script's panic with its message: the shader's file and line.
    panic!("{message}");
}
