//! Adds an rpath to libtorch's lib/ (from `LIBTORCH`, set in .cargo/config.toml) so the
//! binary and its tests find libtorch without LD_LIBRARY_PATH.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(libtorch) = std::env::var("LIBTORCH") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{libtorch}/lib");
    }
}
