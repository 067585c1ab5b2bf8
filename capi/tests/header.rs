//! include/lightglue.h is what cbindgen makes of src/ now: a stale header fails here.
//! `LIGHTGLUE_UPDATE_HEADER=1 cargo test --release -p lightglue-c --test header` rewrites it.

use std::path::Path;

#[test]
fn header_is_current() {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(crate_dir.join("cbindgen.toml")).unwrap();
    let mut generated = Vec::new();
    cbindgen::Builder::new()
        .with_crate(crate_dir)
        .with_config(config)
        .generate()
        .expect("cbindgen parses src/")
        .write(&mut generated);
    let generated = String::from_utf8(generated).unwrap();
    let path = crate_dir.join("include/lightglue.h");
    if std::env::var("LIGHTGLUE_UPDATE_HEADER").is_ok_and(|v| !v.is_empty() && v != "0") {
        std::fs::write(&path, &generated).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "{} is stale: regenerate it with LIGHTGLUE_UPDATE_HEADER=1 cargo test --release -p \
         lightglue-c --test header, and commit it",
        path.display()
    );
}
