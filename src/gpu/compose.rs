//! Composing WGSL: `#import shared/NAME` lines pull in `shaders/shared/NAME.wgsl`, and
//! `const NAME: u32 = ...;` declarations can be given other values (register tiles per
//! adapter). The pseudo-constant [`F16`]`=1` switches a shader's storage aliases to f16 (see
//! [`specialize_text`]), so one source serves both precisions. Also compiled into `build.rs`, which composes and validates every shader at build
//! time, so this file depends on nothing else of the crate.

// `compose` and `parse_variants` run in build.rs; at run time the crate only specialises.
#![allow(dead_code)]

use std::collections::BTreeSet;

/// Where a line of a composed shader came from: (file under `shaders/`, 1-based line).
pub type LineMap = Vec<(String, u32)>;

/// A specialisation: a shader's name and the constants it sets.
pub type Variant = (String, Vec<(String, u32)>);

/// `text` (the file `name` under `shaders/`) with each `#import shared/X` replaced by the text
/// that `read("shared/X")` gives, each import at most once, and where each line came from.
pub fn compose(
    name: &str,
    text: &str,
    read: &dyn Fn(&str) -> Option<String>,
) -> Result<(String, LineMap), String> {
    let mut out = String::with_capacity(text.len() * 2);
    let mut map = LineMap::new();
    let mut seen = BTreeSet::new();
    for (i, line) in text.lines().enumerate() {
        let Some(import) = line.trim().strip_prefix("#import ") else {
            out.push_str(line);
            out.push('\n');
            map.push((format!("{name}.wgsl"), i as u32 + 1));
            continue;
        };
        let import = import.trim();
        if !import.starts_with("shared/") {
            return Err(format!(
                "{name}:{}: only shared/ files can be imported, not `{import}`",
                i + 1
            ));
        }
        if !seen.insert(import.to_string()) {
            continue;
        }
        let body = read(import)
            .ok_or_else(|| format!("{name}:{}: no shaders/{import}.wgsl to import", i + 1))?;
        for (j, l) in body.lines().enumerate() {
            if l.trim().starts_with("#import") {
                return Err(format!("{import}:{}: shared files do not import", j + 1));
            }
            out.push_str(l);
            out.push('\n');
            map.push((format!("{import}.wgsl"), j as u32 + 1));
        }
    }
    Ok((out, map))
}

/// Not a constant of any shader: `F16=1` in a specialisation turns each `alias NAME = ...;`
/// whose type names `f32` into the same type of `f16` and enables the extension. Shaders
/// declare such aliases only for what they keep in storage (activations), never for their
/// arithmetic, which stays f32.
pub const F16: &str = "F16";

/// `text` with the value of each `const NAME: u32 = ...;` of `consts` replaced; every name
/// must be declared. With [`F16`]`=1`, the `alias` lines switch to f16 (at least one must
/// exist) and `enable f16;` goes in front of the first line, so that line numbers stay those
/// of the source.
pub fn specialize_text(text: &str, consts: &[(&str, u32)]) -> Result<String, String> {
    let f16 = consts.iter().any(|&(n, v)| n == F16 && v != 0);
    let consts: Vec<(&str, u32)> = consts.iter().copied().filter(|(n, _)| *n != F16).collect();
    let mut out = String::with_capacity(text.len() + 16);
    if f16 {
        out.push_str("enable f16; ");
    }
    let mut aliases = 0;
    let mut found = vec![false; consts.len()];
    for line in text.lines() {
        let trimmed = line.trim_start();
        if f16 && trimmed.starts_with("alias ") && trimmed.contains("f32") {
            out.push_str(&line.replace("f32", "f16"));
            out.push('\n');
            aliases += 1;
            continue;
        }
        let hit = consts
            .iter()
            .enumerate()
            .find(|(_, (name, _))| trimmed.starts_with(&format!("const {name}: u32 =")));
        match hit {
            Some((i, (name, value))) => {
                out.push_str(&format!("const {name}: u32 = {value}u;"));
                found[i] = true;
            }
            None => out.push_str(line),
        }
        out.push('\n');
    }
    if f16 && aliases == 0 {
        return Err("F16=1, but no `alias NAME = f32;` to switch to f16".into());
    }
    match found.iter().position(|f| !f) {
        Some(i) => Err(format!(
            "no `const {}: u32 = ...;` to specialise",
            consts[i].0
        )),
        None => Ok(out),
    }
}

/// The variants `build.rs` validates besides each shader's defaults, from
/// `shaders/variants.txt`: one per line, `FILE NAME=VALUE ...` (`#` starts a comment).
pub fn parse_variants(text: &str) -> Result<Vec<Variant>, String> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        let mut words = line.split_whitespace();
        let Some(file) = words.next() else { continue };
        let consts = words
            .map(|w| {
                let (n, v) = w.split_once('=').ok_or(())?;
                Ok((n.to_string(), v.parse::<u32>().map_err(|_| ())?))
            })
            .collect::<Result<Vec<_>, ()>>()
            .map_err(|_| format!("variants.txt:{}: expected NAME=VALUE", i + 1))?;
        out.push((file.to_string(), consts));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imports_are_inlined_once_with_their_lines() {
        let read = |n: &str| (n == "shared/math").then(|| "fn f() {}\nfn g() {}\n".to_string());
        let (text, map) = compose(
            "a",
            "x\n#import shared/math\n#import shared/math\ny\n",
            &read,
        )
        .unwrap();
        assert_eq!(text, "x\nfn f() {}\nfn g() {}\ny\n");
        assert_eq!(map[2], ("shared/math.wgsl".into(), 2));
        assert_eq!(map[3], ("a.wgsl".into(), 4));
        assert!(compose("a", "#import shared/nope\n", &read).is_err());
        assert!(compose("a", "#import other\n", &read).is_err());
    }

    #[test]
    fn f16_switches_the_storage_aliases_and_keeps_lines() {
        let src = "// k\nalias act4 = vec4<f32>;\nconst BK: u32 = 16u;\nvar<private> a: f32;\n";
        let t = specialize_text(src, &[("BK", 32), (F16, 1)]).unwrap();
        assert_eq!(
            t,
            "enable f16; // k\nalias act4 = vec4<f16>;\nconst BK: u32 = 32u;\nvar<private> a: f32;\n"
        );
        assert_eq!(specialize_text(src, &[(F16, 0)]).unwrap(), src);
        assert!(specialize_text("const BK: u32 = 1u;\n", &[(F16, 1)]).is_err());
    }

    #[test]
    fn variants_parse() {
        let v = parse_variants("# c\nlinear TM=16 TN=16\n\ndisk/conv TY=4 # x\n").unwrap();
        assert_eq!(
            v[0],
            ("linear".into(), vec![("TM".into(), 16), ("TN".into(), 16)])
        );
        assert_eq!(v[1].0, "disk/conv");
        assert!(parse_variants("linear TM").is_err());
    }
}
