//! Preprocessing of ONNX encoders: orient, resize, scale, normalise, lay out.

use crate::area::area_weights;
use crate::encoder::{InputBatch, Preprocess};
use crate::error::FeatureError;
use crate::frame::{Frame, Orientation};
use crate::resample::bilinear_resize;
use crate::spec::{EncoderSpec, Filter, Layout};
use image::imageops::{self, FilterType};
use image::{ImageBuffer, Rgb};

/// The preprocessing an [`EncoderSpec`] describes.
#[derive(Debug, Clone)]
pub struct ImagePreprocess {
    name: String,
    orientation: Orientation,
    size: [usize; 2],
    filter: Filter,
    scale: f32,
    mean: [f32; 3],
    std: [f32; 3],
    layout: Layout,
}

impl ImagePreprocess {
    /// The preprocessing of `spec`.
    pub fn new(spec: &EncoderSpec) -> Self {
        ImagePreprocess {
            name: spec.name.clone().unwrap_or_default(),
            orientation: spec.orientation,
            size: spec.resize.size,
            filter: spec.resize.filter,
            scale: spec.scale,
            mean: spec.mean,
            std: spec.std,
            layout: spec.layout,
        }
    }

    /// The tensor shape of a batch of `n` frames.
    pub fn shape(&self, n: usize) -> Vec<usize> {
        let [h, w] = self.size;
        match self.layout {
            Layout::Nchw => vec![n, 3, h, w],
            Layout::Nhwc => vec![n, h, w, 3],
        }
    }

    /// The oriented frame as 0..1 RGB values, at its own size.
    fn oriented(&self, f: &Frame<'_>) -> Vec<f32> {
        let mut src = Vec::with_capacity(f.height * f.width * 3);
        for y in 0..f.height {
            src.extend(f.row(y, self.orientation).iter().map(|v| *v as f32 / 255.0));
        }
        src
    }

    /// The oriented frame resized to the model size, as 0..1 RGB values.
    fn resized(&self, f: &Frame<'_>) -> Vec<f32> {
        let [h, w] = self.size;
        if [f.height, f.width] == self.size {
            return self.oriented(f);
        }
        let ty = match self.filter {
            Filter::Bilinear => return bilinear_resize(f, self.orientation, h, w),
            Filter::Area => return area_resize(&self.oriented(f), f.height, f.width, h, w),
            Filter::Nearest => FilterType::Nearest,
            Filter::Bicubic => FilterType::CatmullRom,
            Filter::Lanczos3 => FilterType::Lanczos3,
        };
        let img: ImageBuffer<Rgb<f32>, Vec<f32>> =
            ImageBuffer::from_raw(f.width as u32, f.height as u32, self.oriented(f))
                .expect("length checked");
        imageops::resize(&img, w as u32, h as u32, ty).into_raw()
    }
}

/// Exact box-average resize of an interleaved RGB image.
fn area_resize(src: &[f32], sh: usize, sw: usize, h: usize, w: usize) -> Vec<f32> {
    let wy = area_weights(sh, h);
    let wx = area_weights(sw, w);
    let mut out = vec![0f32; h * w * 3];
    for (oy, rows) in wy.iter().enumerate() {
        for &(y, ay) in rows {
            for (ox, cols) in wx.iter().enumerate() {
                for &(x, ax) in cols {
                    for c in 0..3 {
                        out[(oy * w + ox) * 3 + c] += ay * ax * src[(y * sw + x) * 3 + c];
                    }
                }
            }
        }
    }
    out
}

impl Preprocess for ImagePreprocess {
    fn prepare(&self, frames: &[Frame<'_>]) -> Result<InputBatch, FeatureError> {
        let [h, w] = self.size;
        let per = h * w * 3;
        let mut data = vec![0f32; frames.len() * per];
        // 0..1 values back to 0..255 before the spec's own scale.
        let k: Vec<(f32, f32)> = (0..3)
            .map(|c| (255.0 * self.scale / self.std[c], self.mean[c] / self.std[c]))
            .collect();
        for (f, out) in frames.iter().zip(data.chunks_mut(per)) {
            if !f.is_consistent() {
                return Err(FeatureError::Encoder {
                    encoder: self.name.clone(),
                    reason: format!(
                        "frame of {} bytes is not {}x{}x3",
                        f.pixels.len(),
                        f.height,
                        f.width
                    ),
                });
            }
            let px = self.resized(f);
            for (i, rgb) in px.chunks(3).enumerate() {
                for c in 0..3 {
                    let v = rgb[c] * k[c].0 - k[c].1;
                    match self.layout {
                        Layout::Nhwc => out[i * 3 + c] = v,
                        Layout::Nchw => out[c * h * w + i] = v,
                    }
                }
            }
        }
        Ok(InputBatch {
            data,
            shape: self.shape(frames.len()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{Pooling, Resize};
    use proptest::prelude::*;

    fn spec(size: [usize; 2], filter: Filter, layout: Layout) -> EncoderSpec {
        EncoderSpec {
            name: Some("t".into()),
            model: "m".into(),
            input: "x".into(),
            layout,
            resize: Resize { size, filter },
            scale: 1.0 / 255.0,
            mean: [0.5, 0.0, 0.0],
            std: [0.5, 1.0, 2.0],
            orientation: Orientation::Upright,
            output: "y".into(),
            dim: 1,
            pooling: Pooling::None,
            projection: None,
        }
    }

    #[test]
    fn normalises_orients_and_lays_out() {
        // 2x2 frame stored bottom-up: stored row 0 (bottom) = 255s, row 1 (top) = 0s.
        let px = [0u8, 0, 0, 0, 0, 0, 255, 255, 255, 255, 255, 255];
        let stored = [&px[6..], &px[..6]].concat();
        let f = Frame {
            pixels: &stored,
            height: 2,
            width: 2,
            bottom_up: true,
        };
        let p = ImagePreprocess::new(&spec([2, 2], Filter::Bicubic, Layout::Nchw));
        let b = p.prepare(&[f]).unwrap();
        assert_eq!(b.shape, vec![1, 3, 2, 2]);
        // Channel 0: (x - 0.5) / 0.5 -> top row -1, bottom row +1.
        assert_eq!(&b.data[0..4], &[-1.0, -1.0, 1.0, 1.0]);
        // Channel 2: x / 2.
        assert_eq!(&b.data[8..12], &[0.0, 0.0, 0.5, 0.5]);
        let p = ImagePreprocess::new(&spec([2, 2], Filter::Bicubic, Layout::Nhwc));
        let b = p.prepare(&[f]).unwrap();
        assert_eq!(b.shape, vec![1, 2, 2, 3]);
        assert_eq!(&b.data[0..3], &[-1.0, 0.0, 0.0]);
    }

    #[test]
    fn area_resize_is_block_mean_and_cubic_keeps_constants() {
        let px: Vec<u8> = (0..4 * 4 * 3).map(|i| (i * 5) as u8).collect();
        let f = Frame {
            pixels: &px,
            height: 4,
            width: 4,
            bottom_up: false,
        };
        let mut s = spec([2, 2], Filter::Area, Layout::Nhwc);
        s.mean = [0.0; 3];
        s.std = [1.0; 3];
        s.scale = 1.0;
        let b = ImagePreprocess::new(&s).prepare(&[f]).unwrap();
        let mean = |idx: [usize; 4]| idx.iter().map(|i| px[*i] as f32).sum::<f32>() / 4.0;
        assert!(
            (b.data[0] - mean([0, 3, 12, 15])).abs() < 1e-3,
            "{}",
            b.data[0]
        );
        let grey = vec![77u8; 4 * 4 * 3];
        let g = Frame { pixels: &grey, ..f };
        s.resize = Resize {
            size: [7, 9],
            filter: Filter::Bicubic,
        };
        let b = ImagePreprocess::new(&s).prepare(&[g]).unwrap();
        assert_eq!(b.shape, vec![1, 7, 9, 3]);
        assert!(b.data.iter().all(|v| (v - 77.0).abs() < 1e-3));
    }

    proptest! {
        /// Whatever the stored bytes and claimed size, preprocessing gives a batch of
        /// the model's shape with finite values, or an error: never a panic.
        #[test]
        fn any_frame_gives_a_batch_or_an_error(
            h in 0usize..24, w in 0usize..24, extra in -3i64..3, bottom_up: bool,
            out in (1usize..12, 1usize..12), filter in 0usize..5, seed: u8,
        ) {
            let len = ((h * w * 3) as i64 + extra).max(0) as usize;
            let px: Vec<u8> = (0..len).map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed)).collect();
            let f = Frame { pixels: &px, height: h, width: w, bottom_up };
            let filter = [Filter::Nearest, Filter::Bilinear, Filter::Bicubic, Filter::Lanczos3, Filter::Area][filter];
            let p = ImagePreprocess::new(&spec([out.0, out.1], filter, Layout::Nchw));
            match p.prepare(&[f, f]) {
                Ok(b) => {
                    prop_assert!(f.is_consistent());
                    prop_assert_eq!(b.shape, vec![2, 3, out.0, out.1]);
                    prop_assert_eq!(b.data.len(), 2 * 3 * out.0 * out.1);
                    prop_assert!(b.data.iter().all(|v| v.is_finite()));
                }
                Err(e) => {
                    prop_assert!(!f.is_consistent());
                    prop_assert!(e.to_string().contains("is not"), "{}", e);
                }
            }
        }
    }
}
