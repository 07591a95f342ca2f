//! Links against libtorch at run time where it was found at build time (`LIBTORCH`, set by
//! `.cargo/config.toml` to what `cargo xtask setup` unpacks): torch-sys adds no rpath.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Some(dir) = std::env::var_os("LIBTORCH") {
        let lib = std::path::Path::new(&dir).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
