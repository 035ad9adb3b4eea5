//! Encoder spec files (JSON or TOML): what an ONNX model expects and returns.
//!
//! ```toml
//! name = "gr1"
//! model = "gr1_encoder.onnx"        # relative to the spec file
//! input = "image"
//! layout = "nchw"                   # or "nhwc"
//! output = "feature"
//! dim = 384
//! resize = { size = [224, 224], filter = "bicubic" }
//! scale = 0.00392156862745098       # x * scale, then (x - mean) / std per channel
//! mean = [0.485, 0.456, 0.406]
//! std = [0.229, 0.224, 0.225]
//! orientation = "upright"           # what the model was trained on
//! pooling = "none"                  # "mean"/"cls" for (N, L, C) outputs
//! # projection = "proj.npy"         # optional (C, dim) f32 matrix applied last
//! ```

use crate::error::{FeatureError, SpecError};
use crate::frame::Orientation;
use raid_schemas::ids::sha256_hex;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Memory layout of the model's image input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// (N, 3, H, W).
    #[default]
    Nchw,
    /// (N, H, W, 3).
    Nhwc,
}

/// Resampling filter of the resize step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Filter {
    /// The nearest source pixel, no blending.
    Nearest,
    /// Linear interpolation (triangle filter).
    Bilinear,
    /// Cubic convolution, a = -0.5 (Catmull-Rom), as PIL/torchvision `BICUBIC`.
    #[default]
    Bicubic,
    /// Lanczos, 3 lobes.
    Lanczos3,
    /// Exact box average (area).
    Area,
}

/// Output size and filter of the resize step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resize {
    /// (height, width) of the model input.
    pub size: [usize; 2],
    /// How pixels are resampled to `size` (default bicubic).
    #[serde(default)]
    pub filter: Filter,
}

/// How an (N, L, C) output becomes one vector per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pooling {
    /// The output already is (N, C).
    #[default]
    None,
    /// Mean over L.
    Mean,
    /// The first token (a class token).
    Cls,
}

impl Pooling {
    /// The name a spec file gives it (`none`, `mean`, `cls`).
    pub fn name(self) -> &'static str {
        match self {
            Pooling::None => "none",
            Pooling::Mean => "mean",
            Pooling::Cls => "cls",
        }
    }
}

fn default_scale() -> f32 {
    1.0 / 255.0
}

/// A parsed encoder spec with paths made absolute.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSpec {
    /// Human name (default: the spec file's stem).
    #[serde(default)]
    pub name: Option<String>,
    /// The ONNX model file.
    pub model: PathBuf,
    /// Name of the image input.
    pub input: String,
    /// Axis order of the input tensor (`nchw` or `nhwc`).
    #[serde(default)]
    pub layout: Layout,
    /// Size and filter frames are resized to before normalisation.
    pub resize: Resize,
    /// Multiplier applied to 0..255 pixel values.
    #[serde(default = "default_scale")]
    pub scale: f32,
    /// Per-channel mean subtracted after scaling.
    #[serde(default)]
    pub mean: [f32; 3],
    /// Per-channel std divided by after the mean.
    #[serde(default = "ones")]
    pub std: [f32; 3],
    /// Row order the model expects.
    #[serde(default)]
    pub orientation: Orientation,
    /// Name of the output holding the features.
    pub output: String,
    /// Width of the final feature vector.
    pub dim: usize,
    /// Pooling of token outputs.
    #[serde(default)]
    pub pooling: Pooling,
    /// Optional `.npy` f32 matrix (C, dim) applied after pooling.
    #[serde(default)]
    pub projection: Option<PathBuf>,
}

fn ones() -> [f32; 3] {
    [1.0; 3]
}

impl EncoderSpec {
    /// Reads a spec from a `.toml` or `.json` file; relative paths are resolved
    /// against the spec's folder.
    pub fn load(path: &Path) -> Result<EncoderSpec, FeatureError> {
        let bad = |source: SpecError| FeatureError::Spec {
            path: path.to_path_buf(),
            source,
        };
        let text = std::fs::read_to_string(path).map_err(|e| bad(SpecError::Read(e)))?;
        let mut spec: EncoderSpec = if path.extension().is_some_and(|e| e == "toml") {
            toml::from_str(&text).map_err(|e| bad(SpecError::Toml(e)))?
        } else {
            serde_json::from_str(&text).map_err(|e| bad(SpecError::Json(e)))?
        };
        let dir = path.parent().unwrap_or(Path::new("."));
        let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
        spec.model = dir.join(&spec.model);
        spec.projection = spec.projection.map(|p| dir.join(p));
        if spec.name.is_none() {
            spec.name = path.file_stem().map(|s| s.to_string_lossy().into_owned());
        }
        spec.validate().map_err(bad)?;
        Ok(spec)
    }

    fn validate(&self) -> Result<(), SpecError> {
        if self.dim == 0 {
            return Err(SpecError::Dim);
        }
        if self.resize.size.contains(&0) {
            return Err(SpecError::Size);
        }
        if let Some(i) = self.std.iter().position(|s| *s == 0.0 || !s.is_finite()) {
            return Err(SpecError::Std(i));
        }
        Ok(())
    }

    /// The canonical description an encoder id is derived from: file contents by
    /// hash, every preprocessing choice, nothing cosmetic (name, paths).
    pub fn canonical(&self) -> Result<serde_json::Value, FeatureError> {
        let hash = |p: &Path| -> Result<String, FeatureError> {
            std::fs::read(p)
                .map(|b| sha256_hex(&b))
                .map_err(|source| FeatureError::ModelFile {
                    path: p.to_path_buf(),
                    source,
                })
        };
        let projection = match &self.projection {
            Some(p) => Some(hash(p)?),
            None => None,
        };
        Ok(serde_json::json!({
            "model_sha256": hash(&self.model)?,
            "input": self.input,
            "layout": self.layout,
            "resize": self.resize,
            "scale": self.scale,
            "mean": self.mean,
            "std": self.std,
            "orientation": self.orientation,
            "output": self.output,
            "pooling": self.pooling,
            "projection_sha256": projection,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_and_json_specs_parse_with_defaults_and_relative_paths() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("m.onnx"), b"model").unwrap();
        let t = dir.path().join("enc.toml");
        std::fs::write(
            &t,
            "model = \"m.onnx\"\ninput = \"x\"\noutput = \"y\"\ndim = 8\nresize = { size = [4, 4] }\n",
        )
        .unwrap();
        let s = EncoderSpec::load(&t).unwrap();
        assert_eq!(s.name.as_deref(), Some("enc"));
        assert!(s.model.is_absolute() && s.model.ends_with("m.onnx"));
        assert_eq!(
            (s.layout, s.resize.filter, s.pooling),
            (Layout::Nchw, Filter::Bicubic, Pooling::None)
        );
        assert_eq!(s.std, [1.0; 3]);
        let j = dir.path().join("enc.json");
        std::fs::write(
            &j,
            r#"{"model":"m.onnx","input":"x","output":"y","dim":8,"resize":{"size":[4,4]},"name":"other"}"#,
        )
        .unwrap();
        let sj = EncoderSpec::load(&j).unwrap();
        // Same model and preprocessing: same canonical description, whatever the name.
        let before = s.canonical().unwrap();
        assert_eq!(before, sj.canonical().unwrap());
        std::fs::write(dir.path().join("m.onnx"), b"other model").unwrap();
        assert_ne!(before, s.canonical().unwrap());
    }

    #[test]
    fn unknown_keys_and_bad_values_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let t = dir.path().join("e.toml");
        std::fs::write(&t, "model = \"m\"\ninput = \"x\"\noutput = \"y\"\ndim = 8\nresize = { size = [4, 4] }\nmeans = [0,0,0]\n").unwrap();
        let err = EncoderSpec::load(&t).unwrap_err().to_string();
        assert!(err.contains("e.toml") && err.contains("means"), "{err}");
        std::fs::write(
            &t,
            "model = \"m\"\ninput = \"x\"\noutput = \"y\"\ndim = 0\nresize = { size = [4, 4] }\n",
        )
        .unwrap();
        let err = EncoderSpec::load(&t).unwrap_err().to_string();
        assert!(err.contains("`dim` must be positive"), "{err}");
    }
}
