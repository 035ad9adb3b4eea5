//! Bakes the location of the project venv's ONNX Runtime library into the crate, so
//! the binary finds it after `make setup` with no environment variables.

use std::path::{Path, PathBuf};

fn find_onnxruntime(venv: &Path) -> Option<PathBuf> {
    let lib = venv.join("lib");
    for py in std::fs::read_dir(&lib).ok()?.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        let Ok(entries) = std::fs::read_dir(&capi) else {
            continue;
        };
        let mut found: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                    n.starts_with("libonnxruntime.so.") || n == "libonnxruntime.dylib"
                })
            })
            .collect();
        found.sort();
        if let Some(p) = found.pop() {
            return Some(p);
        }
    }
    None
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let venv = manifest.join("../.venv");
    // The stamp `make setup` touches after installing the venv (not the venv itself:
    // cargo would walk gigabytes of site-packages on every build).
    println!(
        "cargo:rerun-if-changed={}",
        venv.join(".installed").display()
    );
    println!("cargo:rerun-if-changed=build.rs");
    if let Some(p) = find_onnxruntime(&venv) {
        let p = p.canonicalize().unwrap_or(p);
        println!("cargo:rustc-env=RAIDSTORE_ORT_DYLIB_BUILD={}", p.display());
    }
}
