//! Finding and loading ONNX Runtime (`ort` with `load-dynamic`), and the device
//! it runs inference on.
//!
//! The library is looked up, in order: `ORT_DYLIB_PATH` (ort's own variable), the
//! path baked in at build time from the project venv (`make setup` installs
//! onnxruntime 1.32.0 there), then a `.venv` beside the executable or the working
//! directory, walking up.

use crate::error::{FeatureError, RuntimeError};
use ort::environment::Environment;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// Where inference runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Device {
    /// ONNX Runtime's CPU provider.
    #[default]
    Cpu,
    /// The CUDA provider (needs onnxruntime-gpu and a GPU); fails when absent.
    Cuda,
}

/// A `--device` that is neither `cpu` nor `cuda`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown device `{0}` (expected cpu or cuda)")]
pub struct UnknownDevice(
    /// The value given.
    pub String,
);

impl std::str::FromStr for Device {
    type Err = UnknownDevice;
    fn from_str(s: &str) -> Result<Self, UnknownDevice> {
        match s {
            "cpu" => Ok(Device::Cpu),
            "cuda" => Ok(Device::Cuda),
            o => Err(UnknownDevice(o.to_string())),
        }
    }
}

static ENV: OnceLock<Result<Environment, RuntimeError>> = OnceLock::new();

/// The process-wide ONNX Runtime environment, loading the library on first use.
pub fn environment() -> Result<&'static Environment, FeatureError> {
    ENV.get_or_init(|| {
        let path = locate().ok_or(RuntimeError::NotFound)?;
        tracing::debug!(path = %path.display(), "loading ONNX Runtime");
        ort::init_from(&path)
            .map_err(|e| RuntimeError::Load {
                path: path.clone(),
                source: Arc::new(e),
            })?
            .with_name("raidstore")
            .build()
            .map_err(|e| RuntimeError::Start {
                path: path.clone(),
                source: Arc::new(e),
            })
    })
    .as_ref()
    .map_err(|e| FeatureError::Runtime(e.clone()))
}

/// Where the ONNX Runtime library is, if anywhere.
pub fn locate() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return Some(PathBuf::from(p));
    }
    if let Some(p) = option_env!("RAIDSTORE_ORT_DYLIB_BUILD").map(PathBuf::from) {
        if p.is_file() {
            return Some(p);
        }
    }
    let starts = [std::env::current_exe().ok(), std::env::current_dir().ok()];
    starts
        .into_iter()
        .flatten()
        .find_map(|s| s.ancestors().find_map(|d| in_venv(&d.join(".venv"))))
}

fn in_venv(venv: &Path) -> Option<PathBuf> {
    for py in std::fs::read_dir(venv.join("lib")).ok()?.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        let mut libs: Vec<PathBuf> = std::fs::read_dir(&capi)
            .ok()?
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("libonnxruntime.so."))
            })
            .collect();
        libs.sort();
        if let Some(p) = libs.pop() {
            return Some(p);
        }
    }
    None
}
