//! ONNX encoders run through ONNX Runtime (`ort`), on CPU or CUDA.

use crate::encoder::{Encoder, EncoderInfo, InputBatch, Preprocess};
use crate::error::FeatureError;
use crate::preprocess::ImagePreprocess;
use crate::runtime::environment;
use crate::spec::{EncoderSpec, Layout, Pooling};
use ort::ep::ExecutionProvider as _;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use std::path::PathBuf;
use std::sync::Arc;

/// Where inference runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Device {
    /// ONNX Runtime's CPU provider.
    #[default]
    Cpu,
    /// The CUDA provider (needs onnxruntime-gpu and a GPU); fails when absent.
    Cuda,
}

impl std::str::FromStr for Device {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(Device::Cpu),
            "cuda" => Ok(Device::Cuda),
            o => Err(format!("unknown device `{o}` (expected cpu or cuda)")),
        }
    }
}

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
        let canonical = spec.canonical()?;
        let env = environment()?;
        let mut builder = Session::builder(env).map_err(|e| model_err(e.to_string()))?;
        if device == Device::Cuda {
            let cuda = ort::ep::CUDA::default();
            if !ort::ep::CUDA::is_available().unwrap_or(false) {
                return Err(FeatureError::Runtime(
                    "--device cuda: this ONNX Runtime has no CUDA execution provider \
                     (install onnxruntime-gpu and point ORT_DYLIB_PATH at its library)"
                        .into(),
                ));
            }
            builder = builder
                .with_execution_providers([cuda.build().error_on_failure()])
                .map_err(|e| FeatureError::Runtime(format!("CUDA execution provider: {e}")))?;
        }
        let session = builder
            .commit_from_file(&spec.model)
            .map_err(|e| model_err(e.to_string()))?;
        check_input(&session, &spec).map_err(&model_err)?;
        let out_width = check_output(&session, &spec).map_err(&model_err)?;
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
        let name = spec.name.clone().unwrap_or_else(|| "onnx".into());
        let info = EncoderInfo::new(&name, "onnx", spec.dim, camera, canonical);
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
}

fn check_input(session: &Session, spec: &EncoderSpec) -> Result<(), String> {
    let names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
    let input = session
        .inputs()
        .iter()
        .find(|i| i.name() == spec.input)
        .ok_or_else(|| {
            format!(
                "has no input `{}` (inputs: {})",
                spec.input,
                names.join(", ")
            )
        })?;
    let ValueType::Tensor { ty, shape, .. } = input.dtype() else {
        return Err(format!("input `{}` is not a tensor", spec.input));
    };
    if *ty != TensorElementType::Float32 {
        return Err(format!(
            "input `{}` is {ty:?}, expected float32",
            spec.input
        ));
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
        return Err(format!(
            "input `{}` has shape {:?}, but the spec gives {:?} images ({} {}x{})",
            spec.input,
            &shape[..],
            spec.layout,
            3,
            h,
            w
        ));
    }
    Ok(())
}

/// Checks the output exists and returns its static feature width, if known.
fn check_output(session: &Session, spec: &EncoderSpec) -> Result<Option<usize>, String> {
    let names: Vec<&str> = session.outputs().iter().map(|o| o.name()).collect();
    let out = session
        .outputs()
        .iter()
        .find(|o| o.name() == spec.output)
        .ok_or_else(|| {
            format!(
                "has no output `{}` (outputs: {})",
                spec.output,
                names.join(", ")
            )
        })?;
    let ValueType::Tensor { ty, shape, .. } = out.dtype() else {
        return Err(format!("output `{}` is not a tensor", spec.output));
    };
    if *ty != TensorElementType::Float32 {
        return Err(format!(
            "output `{}` is {ty:?}, expected float32",
            spec.output
        ));
    }
    let rank = match spec.pooling {
        Pooling::None => 2,
        Pooling::Mean | Pooling::Cls => 3,
    };
    if shape.len() != rank {
        return Err(format!(
            "output `{}` has rank {} ({:?}), pooling `{:?}` needs rank {rank}",
            spec.output,
            shape.len(),
            &shape[..],
            spec.pooling
        ));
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
        ndarray_npy::read_npy(path).map_err(|e| bad(format!("reading a 2-D f32 .npy: {e}")))?;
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
        let input = TensorRef::from_array_view((batch.shape.clone(), batch.data.as_slice()))
            .map_err(|e| fail(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.spec.input.as_str() => input])
            .map_err(|e| fail(e.to_string()))?;
        let value = outputs
            .get(&self.spec.output)
            .ok_or_else(|| fail(format!("no output `{}`", self.spec.output)))?;
        let (shape, data) = value
            .try_extract_tensor::<f32>()
            .map_err(|e| fail(format!("output `{}`: {e}", self.spec.output)))?;
        let dims: Vec<usize> = shape.iter().map(|d| *d as usize).collect();
        let pooled = pool(self.spec.pooling, &dims, data, n).map_err(&fail)?;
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
fn pool(pooling: Pooling, dims: &[usize], data: &[f32], n: usize) -> Result<Vec<f32>, String> {
    if dims.first() != Some(&n) {
        return Err(format!("output has shape {dims:?} for a batch of {n}"));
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
        _ => Err(format!(
            "output shape {dims:?} does not fit pooling `{pooling:?}`"
        )),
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
            .contains("batch of 1"));
        let m = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0]; // (2, 3)
        assert_eq!(project(&[2.0, 3.0], 2, &m, 3), vec![2.0, 3.0, 5.0]);
    }
}
