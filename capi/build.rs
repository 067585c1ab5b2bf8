//! liblightglue.so gets a SONAME on Linux, so programs linked to it record its name, not the
//! path they were linked against.

fn main() {
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux") {
        println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,liblightglue.so");
    }
}
