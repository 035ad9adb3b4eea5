//! The built-in encoder: weight-free, deterministic, needs no download.
//!
//! What it is, plainly: the upright frame is area-averaged to a 16x16 RGB thumbnail
//! (768 values in [-0.5, 0.5]), and a fixed random projection (Rademacher signs from
//! a seeded ChaCha stream, scaled by 1/sqrt(768)) maps it to 384 dims. Random
//! projections roughly preserve distances between thumbnails, so similar-looking
//! frames get similar features. It knows colour and layout, nothing of objects or
//! semantics: it lets the whole pipeline run on a fresh machine, it is not GR-1.

use crate::area::area_weights;
use crate::encoder::{Encoder, EncoderInfo, EncoderKind, InputBatch, Loaded, Preprocess};
use crate::error::FeatureError;
use crate::frame::{Frame, Orientation};
use crate::runtime::Device;
use crate::spec::EncoderSpec;
use rand::RngCore;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Name under which the built-in encoder is known.
pub const BUILTIN: &str = "builtin";
/// Thumbnail side length.
pub const GRID: usize = 16;
/// Output width (GR-1's feature width, so downstream shapes match).
pub const DIM: usize = 384;
/// Seed of the projection.
pub const SEED: u64 = 0x5241_4944; // "RAID"
/// Version of the recipe; bumping it gives a new encoder id.
const VERSION: u32 = 1;

/// The built-in encoder for one camera.
pub struct BuiltinEncoder {
    info: EncoderInfo,
    pre: Arc<Thumbnail>,
    /// `GRID*GRID*3` rows of `DIM` values.
    projection: Vec<f32>,
}

/// Preprocessing of the built-in encoder: the upright 16x16 thumbnail.
struct Thumbnail;

impl Preprocess for Thumbnail {
    fn prepare(&self, frames: &[Frame<'_>]) -> Result<InputBatch, FeatureError> {
        let n_in = GRID * GRID * 3;
        let mut data = vec![0f32; frames.len() * n_in];
        for (f, out) in frames.iter().zip(data.chunks_mut(n_in)) {
            if !f.is_consistent() {
                return Err(FeatureError::Encoder {
                    encoder: BUILTIN.into(),
                    reason: format!(
                        "frame of {} bytes is not {}x{}x3",
                        f.pixels.len(),
                        f.height,
                        f.width
                    ),
                });
            }
            thumbnail(f, out);
        }
        Ok(InputBatch {
            data,
            shape: vec![frames.len(), n_in],
        })
    }
}

/// Writes the centred `GRID x GRID x 3` area thumbnail of `f` into `out`.
fn thumbnail(f: &Frame<'_>, out: &mut [f32]) {
    let wy = area_weights(f.height, GRID);
    let wx = area_weights(f.width, GRID);
    out.fill(0.0);
    for (oy, rows) in wy.iter().enumerate() {
        for &(y, ay) in rows {
            let row = f.row(y, Orientation::Upright);
            for (ox, cols) in wx.iter().enumerate() {
                let cell = &mut out[(oy * GRID + ox) * 3..(oy * GRID + ox) * 3 + 3];
                for &(x, ax) in cols {
                    let w = ay * ax / 255.0;
                    for c in 0..3 {
                        cell[c] += w * row[x * 3 + c] as f32;
                    }
                }
            }
        }
    }
    for v in out.iter_mut() {
        *v -= 0.5;
    }
}

/// The fixed projection: Rademacher signs / sqrt(n_in), row-major (n_in, DIM).
fn projection() -> Vec<f32> {
    let n_in = GRID * GRID * 3;
    let scale = 1.0 / (n_in as f32).sqrt();
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let mut out = Vec::with_capacity(n_in * DIM);
    while out.len() < n_in * DIM {
        let bits = rng.next_u64();
        for b in 0..64 {
            if out.len() == n_in * DIM {
                break;
            }
            out.push(if bits >> b & 1 == 1 { scale } else { -scale });
        }
    }
    out
}

impl BuiltinEncoder {
    /// The built-in encoder reading `camera`.
    pub fn new(camera: &str) -> Self {
        let spec = serde_json::json!({
            "recipe": "area-thumbnail + rademacher projection",
            "version": VERSION,
            "grid": GRID,
            "seed": SEED,
            "orientation": "upright",
        });
        BuiltinEncoder {
            info: EncoderInfo::new(BUILTIN, BUILTIN, DIM, camera, spec),
            pre: Arc::new(Thumbnail),
            projection: projection(),
        }
    }
}

impl Encoder for BuiltinEncoder {
    fn info(&self) -> &EncoderInfo {
        &self.info
    }

    fn preprocessor(&self) -> Arc<dyn Preprocess> {
        self.pre.clone()
    }

    fn encode(&mut self, batch: &InputBatch) -> Result<Vec<f32>, FeatureError> {
        let n_in = GRID * GRID * 3;
        if batch.shape.len() != 2 || batch.shape[1] != n_in {
            return Err(FeatureError::Encoder {
                encoder: BUILTIN.into(),
                reason: format!("input shape {:?}, expected [N, {n_in}]", batch.shape),
            });
        }
        let mut out = vec![0f32; batch.len() * DIM];
        for (x, y) in batch.data.chunks(n_in).zip(out.chunks_mut(DIM)) {
            for (xi, row) in x.iter().zip(self.projection.chunks(DIM)) {
                for (yj, pj) in y.iter_mut().zip(row) {
                    *yj += xi * pj;
                }
            }
        }
        Ok(out)
    }
}

/// The `builtin` kind in the encoder registry: named by `builtin`, nothing to load.
pub struct BuiltinKind;

impl EncoderKind for BuiltinKind {
    fn name(&self) -> &'static str {
        BUILTIN
    }

    fn accepts(&self, arg: &str) -> bool {
        arg == BUILTIN
    }

    fn describe(&self, _arg: &str, camera: &str) -> Result<EncoderInfo, FeatureError> {
        Ok(BuiltinEncoder::new(camera).info().clone())
    }

    fn load(
        &self,
        _arg: &str,
        _name: Option<&str>,
        camera: &str,
        _device: Device,
    ) -> Result<Loaded, FeatureError> {
        Ok((Box::new(BuiltinEncoder::new(camera)), None))
    }

    fn reload(
        &self,
        _info: &EncoderInfo,
        _source: Option<&EncoderSpec>,
        camera: &str,
        _device: Device,
    ) -> Result<Loaded, FeatureError> {
        Ok((Box::new(BuiltinEncoder::new(camera)), None))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoder::encode_frames;

    fn frame(px: &[u8], bottom_up: bool) -> Frame<'_> {
        Frame {
            pixels: px,
            height: 32,
            width: 32,
            bottom_up,
        }
    }

    #[test]
    fn deterministic_and_orientation_aware() {
        let mut e = BuiltinEncoder::new("agentview");
        let px: Vec<u8> = (0..32 * 32 * 3).map(|i| (i * 7 % 251) as u8).collect();
        let a = encode_frames(&mut e, &[frame(&px, false)]).unwrap();
        assert_eq!(a.len(), DIM);
        assert_eq!(
            a,
            encode_frames(&mut BuiltinEncoder::new("agentview"), &[frame(&px, false)]).unwrap()
        );
        // The same pixels stored bottom-up are a different (flipped) image...
        let b = encode_frames(&mut e, &[frame(&px, true)]).unwrap();
        assert_ne!(a, b);
        // ...and flipping the bytes back gives the upright features exactly.
        let flipped: Vec<u8> = px.chunks(32 * 3).rev().flatten().copied().collect();
        assert_eq!(a, encode_frames(&mut e, &[frame(&flipped, true)]).unwrap());
    }

    #[test]
    fn projection_keeps_thumbnail_distances_roughly() {
        let mut e = BuiltinEncoder::new("agentview");
        let grey = |v: u8| vec![v; 32 * 32 * 3];
        let (a, b, c) = (grey(100), grey(110), grey(250));
        let f = encode_frames(
            &mut e,
            &[frame(&a, false), frame(&b, false), frame(&c, false)],
        )
        .unwrap();
        let d = |i: usize, j: usize| -> f32 {
            f[i * DIM..(i + 1) * DIM]
                .iter()
                .zip(&f[j * DIM..(j + 1) * DIM])
                .map(|(x, y)| (x - y).powi(2))
                .sum::<f32>()
                .sqrt()
        };
        assert!(d(0, 1) < d(0, 2) / 5.0, "{} vs {}", d(0, 1), d(0, 2));
    }

    #[test]
    fn id_depends_on_camera() {
        assert_ne!(
            BuiltinEncoder::new("agentview").info().id,
            BuiltinEncoder::new("eye_in_hand").info().id
        );
    }

    #[test]
    fn inconsistent_frame_is_refused() {
        let e = BuiltinEncoder::new("agentview");
        let px = vec![0u8; 10];
        let err = e
            .preprocessor()
            .prepare(&[frame(&px, false)])
            .unwrap_err()
            .to_string();
        assert!(err.contains("not 32x32x3"), "{err}");
    }
}
