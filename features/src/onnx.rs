//! ONNX encoders run through ONNX Runtime (`ort`), on CPU or CUDA.

use crate::encoder::{Encoder, EncoderInfo, EncoderKind, InputBatch, Loaded, Preprocess};
use crate::error::{FeatureError, PoolError, RuntimeError};
use crate::models::pretrained;
use crate::preprocess::ImagePreprocess;
use crate::runtime::{environment, Device};
use crate::spec::{EncoderSpec, Layout, Pooling};
use ort::ep::ExecutionProvider as _;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Name of the ONNX kind in the registry (`kind` of its entries).
pub const ONNX: &str = "onnx";

/// An ONNX model behind an [`EncoderSpec`].
pub struct OnnxEncoder {
    info: EncoderInfo,
    session: Session,
    spec: EncoderSpec,
    pre: Arc<ImagePreprocess>,
    /// (C, dim) row-major, applied after pooling.
    projection: Option<(usize, Vec<f32>)>,
}

impl OnnxEncoder {
    /// Loads the model of `spec` for `camera` and checks it against the spec: the
    /// input exists and takes f32 images of the spec's size, the output exists and
    /// its width (when static) agrees with pooling, projection and `dim`.
    pub fn load(spec: EncoderSpec, camera: &str, device: Device) -> Result<Self, FeatureError> {
        let model_err = |reason: String| FeatureError::Model {
            path: spec.model.clone(),
            reason,
        };
        if !spec.model.is_file() {
            return Err(model_err("file not found".into()));
        }
        let info = OnnxEncoder::info_of(&spec, camera)?;
        let env = environment()?;
        let session_err = |source: ort::Error| FeatureError::Session {
            path: spec.model.clone(),
            source,
        };
        let mut builder = Session::builder(env).map_err(session_err)?;
        if device == Device::Cuda {
            let cuda = ort::ep::CUDA::default();
            if !ort::ep::CUDA::is_available().unwrap_or(false) {
                return Err(RuntimeError::NoCuda.into());
            }
            builder = builder
                .with_execution_providers([cuda.build().error_on_failure()])
                .map_err(|e| {
                    FeatureError::Cuda(ort::Error::new_with_code(e.code(), e.message()))
                })?;
        }
        let session = builder.commit_from_file(&spec.model).map_err(session_err)?;
        check_input(&session, &spec)?;
        let out_width = check_output(&session, &spec)?;
        let projection = match &spec.projection {
            None => None,
            Some(p) => Some(load_projection(p, spec.dim)?),
        };
        let width_after_pool = projection.as_ref().map_or(spec.dim, |(c, _)| *c);
        if let Some(w) = out_width {
            if w != width_after_pool {
                return Err(model_err(format!(
                    "output `{}` has width {w}, but the spec expects {width_after_pool}{}",
                    spec.output,
                    if projection.is_some() {
                        " (the projection's rows)"
                    } else {
                        " (`dim`)"
                    }
                )));
            }
        }
        let pre = Arc::new(ImagePreprocess::new(&spec));
        Ok(OnnxEncoder {
            info,
            session,
            spec,
            pre,
            projection,
        })
    }

    /// The spec the encoder was loaded from.
    pub fn spec(&self) -> &EncoderSpec {
        &self.spec
    }

    /// The identity of `spec`'s encoder for `camera` (hashing the model, not loading it).
    pub fn info_of(spec: &EncoderSpec, camera: &str) -> Result<EncoderInfo, FeatureError> {
        let name = spec.name.clone().unwrap_or_else(|| ONNX.into());
        Ok(EncoderInfo::new(
            &name,
            ONNX,
            spec.dim,
            camera,
            spec.canonical()?,
        ))
    }
}

/// The `onnx` kind in the encoder registry: named by a spec file (`.toml`/`.json`) or
/// by the name of an installed pretrained encoder ([`crate::models`]), registered
/// with that spec so a name alone loads it again.
pub struct OnnxKind;

/// Whether an `--encoder` argument is a spec file rather than a name or id.
fn looks_like_spec(arg: &str) -> bool {
    Path::new(arg).is_file() || has_spec_extension(arg)
}

/// The spec file an `--encoder` argument names: a path, or the installed spec of a
/// pretrained encoder's name (`effnet-lite0`); none for other names and ids.
fn spec_file(arg: &str) -> Option<PathBuf> {
    match pretrained(arg) {
        Some(p) => p.installed(),
        None => looks_like_spec(arg).then(|| PathBuf::from(arg)),
    }
}

/// Reads the spec an argument [`OnnxKind`] accepts names.
fn load_spec(arg: &str) -> Result<EncoderSpec, FeatureError> {
    let path = spec_file(arg).unwrap_or_else(|| PathBuf::from(arg));
    EncoderSpec::load(&path)
}

/// Whether `arg` names an encoder spec file by its extension (`.toml`, `.json`).
pub fn has_spec_extension(arg: &str) -> bool {
    arg.ends_with(".toml") || arg.ends_with(".json")
}

impl EncoderKind for OnnxKind {
    fn name(&self) -> &'static str {
        ONNX
    }

    fn accepts(&self, arg: &str) -> bool {
        spec_file(arg).is_some()
    }

    fn describe(&self, arg: &str, camera: &str) -> Result<EncoderInfo, FeatureError> {
        OnnxEncoder::info_of(&load_spec(arg)?, camera)
    }

    fn load(
        &self,
        arg: &str,
        name: Option<&str>,
        camera: &str,
        device: Device,
    ) -> Result<Loaded, FeatureError> {
        let mut spec = load_spec(arg)?;
        if let Some(n) = name {
            spec.name = Some(n.to_string());
        }
        let enc = OnnxEncoder::load(spec.clone(), camera, device)?;
        Ok((Box::new(enc), Some(spec)))
    }

    /// Loads the recorded spec, refusing a model that changed since (a new id).
    fn reload(
        &self,
        info: &EncoderInfo,
        source: Option<&EncoderSpec>,
        camera: &str,
        device: Device,
    ) -> Result<Loaded, FeatureError> {
        let spec = source
            .cloned()
            .ok_or_else(|| FeatureError::NoSpec(info.id.clone()))?;
        let enc = OnnxEncoder::load(spec.clone(), camera, device)?;
        if enc.info().id != info.id {
            return Err(FeatureError::Model {
                path: spec.model.clone(),
                reason: format!(
                    "changed since it was registered as {} ({}): that is a new encoder; \
                     pass the spec file to featurise with it",
                    info.name, info.id
                ),
            });
        }
        Ok((Box::new(enc), Some(spec)))
    }
}

/// The error of a model that disagrees with `spec`.
fn model_error(spec: &EncoderSpec, reason: String) -> FeatureError {
    FeatureError::Model {
        path: spec.model.clone(),
        reason,
    }
}

/// Checks the input exists and takes f32 images of the spec's size and layout.
fn check_input(session: &Session, spec: &EncoderSpec) -> Result<(), FeatureError> {
    let bad = |reason: String| model_error(spec, reason);
    let names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
    let input = session
        .inputs()
        .iter()
        .find(|i| i.name() == spec.input)
        .ok_or_else(|| {
            bad(format!(
                "has no input `{}` (inputs: {})",
                spec.input,
                names.join(", ")
            ))
        })?;
    let ValueType::Tensor { ty, shape, .. } = input.dtype() else {
        return Err(bad(format!("input `{}` is not a tensor", spec.input)));
    };
    if *ty != TensorElementType::Float32 {
        return Err(bad(format!(
            "input `{}` is {ty:?}, expected float32",
            spec.input
        )));
    }
    let [h, w] = spec.resize.size;
    let want: [i64; 4] = match spec.layout {
        Layout::Nchw => [-1, 3, h as i64, w as i64],
        Layout::Nhwc => [-1, h as i64, w as i64, 3],
    };
    let ok = shape.len() == 4
        && shape
            .iter()
            .zip(want)
            .skip(1)
            .all(|(d, want)| *d < 0 || *d == want);
    if !ok {
        return Err(bad(format!(
            "input `{}` has shape {:?}, but the spec gives {:?} images ({} {}x{})",
            spec.input,
            &shape[..],
            spec.layout,
            3,
            h,
            w
        )));
    }
    Ok(())
}

/// Checks the output exists and returns its static feature width, if known.
fn check_output(session: &Session, spec: &EncoderSpec) -> Result<Option<usize>, FeatureError> {
    let bad = |reason: String| model_error(spec, reason);
    let names: Vec<&str> = session.outputs().iter().map(|o| o.name()).collect();
    let out = session
        .outputs()
        .iter()
        .find(|o| o.name() == spec.output)
        .ok_or_else(|| {
            bad(format!(
                "has no output `{}` (outputs: {})",
                spec.output,
                names.join(", ")
            ))
        })?;
    let ValueType::Tensor { ty, shape, .. } = out.dtype() else {
        return Err(bad(format!("output `{}` is not a tensor", spec.output)));
    };
    if *ty != TensorElementType::Float32 {
        return Err(bad(format!(
            "output `{}` is {ty:?}, expected float32",
            spec.output
        )));
    }
    let rank = match spec.pooling {
        Pooling::None => 2,
        Pooling::Mean | Pooling::Cls => 3,
    };
    if shape.len() != rank {
        return Err(bad(format!(
            "output `{}` has rank {} ({:?}), pooling `{:?}` needs rank {rank}",
            spec.output,
            shape.len(),
            &shape[..],
            spec.pooling
        )));
    }
    let last = shape[shape.len() - 1];
    Ok((last >= 0).then_some(last as usize))
}

fn load_projection(path: &PathBuf, dim: usize) -> Result<(usize, Vec<f32>), FeatureError> {
    let bad = |reason: String| FeatureError::Model {
        path: path.clone(),
        reason,
    };
    let m: ndarray::Array2<f32> =
        ndarray_npy::read_npy(path).map_err(|source| FeatureError::Projection {
            path: path.clone(),
            source: Box::new(source),
        })?;
    if m.ncols() != dim {
        return Err(bad(format!(
            "projection is {}x{}, its columns must equal dim {dim}",
            m.nrows(),
            m.ncols()
        )));
    }
    let c = m.nrows();
    Ok((c, m.as_standard_layout().iter().copied().collect()))
}

impl Encoder for OnnxEncoder {
    fn info(&self) -> &EncoderInfo {
        &self.info
    }

    fn preprocessor(&self) -> Arc<dyn Preprocess> {
        self.pre.clone()
    }

    fn encode(&mut self, batch: &InputBatch) -> Result<Vec<f32>, FeatureError> {
        let n = batch.len();
        let name = self.info.name.clone();
        let fail = |reason: String| FeatureError::Encoder {
            encoder: name.clone(),
            reason,
        };
        let inference = |source: ort::Error| FeatureError::Inference {
            encoder: name.clone(),
            source,
        };
        let input = TensorRef::from_array_view((batch.shape.clone(), batch.data.as_slice()))
            .map_err(inference)?;
        let outputs = self
            .session
            .run(ort::inputs![self.spec.input.as_str() => input])
            .map_err(inference)?;
        let value = outputs
            .get(&self.spec.output)
            .ok_or_else(|| fail(format!("no output `{}`", self.spec.output)))?;
        let (shape, data) =
            value
                .try_extract_tensor::<f32>()
                .map_err(|source| FeatureError::Output {
                    encoder: name.clone(),
                    output: self.spec.output.clone(),
                    source,
                })?;
        let dims: Vec<usize> = shape.iter().map(|d| *d as usize).collect();
        let pooled =
            pool(self.spec.pooling, &dims, data, n).map_err(|source| FeatureError::Pool {
                encoder: name.clone(),
                source,
            })?;
        let width = pooled.len() / n.max(1);
        let out = match &self.projection {
            None => pooled,
            Some((c, m)) => {
                if width != *c {
                    return Err(fail(format!(
                        "pooled width {width} does not match the projection's {c} rows"
                    )));
                }
                project(&pooled, *c, m, self.spec.dim)
            }
        };
        if out.len() != n * self.spec.dim {
            return Err(fail(format!(
                "output `{}` has shape {dims:?}: {} values per frame, the spec says dim {}",
                self.spec.output,
                out.len() / n.max(1),
                self.spec.dim
            )));
        }
        Ok(out)
    }
}

/// Applies `pooling` to an output of shape `dims` holding `n` frames.
fn pool(pooling: Pooling, dims: &[usize], data: &[f32], n: usize) -> Result<Vec<f32>, PoolError> {
    if dims.first() != Some(&n) {
        return Err(PoolError::Batch {
            dims: dims.to_vec(),
            n,
        });
    }
    match (pooling, dims) {
        (Pooling::None, [_, _]) => Ok(data.to_vec()),
        (Pooling::Cls, [_, l, c]) | (Pooling::Mean, [_, l, c]) if *l > 0 => {
            let mut out = vec![0f32; n * c];
            for (i, o) in out.chunks_mut(*c).enumerate() {
                let frame = &data[i * l * c..(i + 1) * l * c];
                if pooling == Pooling::Cls {
                    o.copy_from_slice(&frame[..*c]);
                } else {
                    for tok in frame.chunks(*c) {
                        for (a, b) in o.iter_mut().zip(tok) {
                            *a += b / *l as f32;
                        }
                    }
                }
            }
            Ok(out)
        }
        _ => Err(PoolError::Shape {
            dims: dims.to_vec(),
            pooling: pooling.name(),
        }),
    }
}

/// `x` (n, c) times `m` (c, dim).
fn project(x: &[f32], c: usize, m: &[f32], dim: usize) -> Vec<f32> {
    let mut out = vec![0f32; x.len() / c * dim];
    for (xr, yr) in x.chunks(c).zip(out.chunks_mut(dim)) {
        for (xi, mr) in xr.iter().zip(m.chunks(dim)) {
            for (y, w) in yr.iter_mut().zip(mr) {
                *y += xi * w;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_and_projection() {
        // 1 frame, 2 tokens, 2 channels.
        let data = [1.0, 2.0, 3.0, 6.0];
        assert_eq!(
            pool(Pooling::Cls, &[1, 2, 2], &data, 1).unwrap(),
            vec![1.0, 2.0]
        );
        assert_eq!(
            pool(Pooling::Mean, &[1, 2, 2], &data, 1).unwrap(),
            vec![2.0, 4.0]
        );
        assert!(pool(Pooling::None, &[1, 2, 2], &data, 1).is_err());
        assert!(pool(Pooling::None, &[2, 2], &data, 1)
            .unwrap_err()
            .to_string()
            .contains("batch of 1"));
        let m = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0]; // (2, 3)
        assert_eq!(project(&[2.0, 3.0], 2, &m, 3), vec![2.0, 3.0, 5.0]);
    }
}
