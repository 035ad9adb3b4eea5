//! Bilinear (triangle-filter) resampling of stored frames, separable and straight
//! from the frame's bytes: the same weights as PIL, torchvision (`antialias=True`)
//! and the `image` crate's `Triangle` compute (the filter widens by the scale when
//! shrinking; edge taps are dropped and the rest renormalised), without the
//! `image` crate's per-pixel generic path, which cost a 224 px model more than the
//! rest of the preprocessing.

use crate::frame::{Frame, Orientation};

/// The source pixels one output pixel blends along an axis: `weights[k]` is the
/// weight of source index `start + k`; the weights sum to 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Taps {
    /// First source index.
    pub start: usize,
    /// Weights of consecutive source indices from `start`.
    pub weights: Vec<f32>,
}

/// The triangle-filter taps of each of `dst` outputs along an axis of `src` pixels,
/// computed as the `image` crate does (f32 centres, support 1 × the shrink factor).
pub fn triangle_taps(src: usize, dst: usize) -> Vec<Taps> {
    let ratio = src as f32 / dst as f32;
    let sratio = ratio.max(1.0);
    let support = sratio;
    (0..dst)
        .map(|o| {
            let centre = (o as f32 + 0.5) * ratio;
            let left = ((centre - support).floor() as i64).clamp(0, src as i64 - 1) as usize;
            let right =
                ((centre + support).ceil() as i64).clamp(left as i64 + 1, src as i64) as usize;
            let centre = centre - 0.5;
            let mut weights: Vec<f32> = (left..right)
                .map(|i| (1.0 - ((i as f32 - centre) / sratio).abs()).max(0.0))
                .collect();
            let sum: f32 = weights.iter().sum();
            weights.iter_mut().for_each(|w| *w /= sum);
            Taps {
                start: left,
                weights,
            }
        })
        .collect()
}

/// `frame` in orientation `want`, bilinearly resized to `h` x `w`, as interleaved
/// RGB in 0..1. Rows first (into a `h` x width buffer), then columns.
pub fn bilinear_resize(frame: &Frame<'_>, want: Orientation, h: usize, w: usize) -> Vec<f32> {
    let sw3 = frame.width * 3;
    let mut rows = vec![0f32; h * sw3];
    for (taps, out) in triangle_taps(frame.height, h)
        .iter()
        .zip(rows.chunks_mut(sw3))
    {
        for (k, wt) in taps.weights.iter().enumerate() {
            let wt = wt / 255.0;
            for (o, p) in out.iter_mut().zip(frame.row(taps.start + k, want)) {
                *o += wt * *p as f32;
            }
        }
    }
    let cols = triangle_taps(frame.width, w);
    let mut out = vec![0f32; h * w * 3];
    for (src, dst) in rows.chunks(sw3).zip(out.chunks_mut(w * 3)) {
        for (taps, px) in cols.iter().zip(dst.chunks_mut(3)) {
            for (k, wt) in taps.weights.iter().enumerate() {
                let s = &src[(taps.start + k) * 3..(taps.start + k) * 3 + 3];
                for c in 0..3 {
                    px[c] += wt * s[c];
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::imageops::{self, FilterType};
    use image::{ImageBuffer, Rgb};
    use proptest::prelude::*;

    #[test]
    fn upsampling_blends_the_two_nearest_pixels_and_keeps_the_edges() {
        // 2 -> 4: centres at -0.25, 0.25, 0.75, 1.25 in source pixels.
        let t = triangle_taps(2, 4);
        assert_eq!(t[0].weights[0], 1.0);
        assert_eq!((t[1].start, t[1].weights.clone()), (0, vec![0.75, 0.25]));
        assert_eq!(t[3].weights.last(), Some(&1.0));
    }

    proptest! {
        /// Any size up or down, either orientation: the `image` crate's Triangle
        /// resize of the oriented frame, to f32 rounding.
        #[test]
        fn equals_the_image_crates_triangle_resize(
            sh in 1usize..40, sw in 1usize..40, h in 1usize..60, w in 1usize..60,
            bottom_up: bool, seed: u8,
        ) {
            let px: Vec<u8> = (0..sh * sw * 3)
                .map(|i| (i as u8).wrapping_mul(37).wrapping_add(seed))
                .collect();
            let f = Frame { pixels: &px, height: sh, width: sw, bottom_up };
            let mut upright = Vec::new();
            for y in 0..sh {
                upright.extend(f.row(y, Orientation::Upright).iter().map(|v| *v as f32 / 255.0));
            }
            let img: ImageBuffer<Rgb<f32>, Vec<f32>> =
                ImageBuffer::from_raw(sw as u32, sh as u32, upright).unwrap();
            let want = imageops::resize(&img, w as u32, h as u32, FilterType::Triangle).into_raw();
            let got = bilinear_resize(&f, Orientation::Upright, h, w);
            prop_assert_eq!(got.len(), want.len());
            let diff = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            prop_assert!(diff < 1e-5, "max diff {}", diff);
        }
    }
}
