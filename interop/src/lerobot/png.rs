//! PNG frames for `--video none`: each frame encoded once, straight from the
//! store's packed RGB (fast deflate; no re-encoding of an already encoded image),
//! the frames of an episode spread over the machine's cores.

use super::read::Frames;
use crate::error::InteropError;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

/// One frame as PNG bytes.
pub fn encode(pixels: &[u8], width: usize, height: usize) -> Result<Vec<u8>, image::ImageError> {
    let mut out = Vec::with_capacity(pixels.len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
        .write_image(pixels, width as u32, height as u32, ExtendedColorType::Rgb8)?;
    Ok(out)
}

/// Every frame of `frames` as PNG, in order; an error names episode, step and camera.
pub fn encode_all(episode: &str, frames: &Frames, n: usize) -> Result<Vec<Vec<u8>>, InteropError> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .min(n.max(1));
    let per = n.div_ceil(threads.max(1)).max(1);
    let parts: Vec<Result<Vec<Vec<u8>>, InteropError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n)
            .step_by(per)
            .map(|start| {
                scope.spawn(move || {
                    (start..(start + per).min(n))
                        .map(|i| {
                            encode(frames.frame(i), frames.width, frames.height).map_err(|error| {
                                InteropError::Png {
                                    episode: episode.to_string(),
                                    step: i,
                                    camera: frames.column.to_string(),
                                    error,
                                }
                            })
                        })
                        .collect()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a PNG thread panicked"))
            .collect()
    });
    let mut out = Vec::with_capacity(n);
    for p in parts {
        out.extend(p?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_through_png() {
        let (w, h, n) = (5, 3, 7);
        let pixels: Vec<u8> = (0..w * h * 3 * n).map(|i| (i * 7 % 251) as u8).collect();
        let frames = Frames {
            column: "agentview_rgb",
            height: h,
            width: w,
            pixels: pixels.clone(),
        };
        let pngs = encode_all("ep", &frames, n).unwrap();
        assert_eq!(pngs.len(), n);
        for (i, png) in pngs.iter().enumerate() {
            let img = image::load_from_memory(png).unwrap().to_rgb8();
            assert_eq!(img.dimensions(), (w as u32, h as u32));
            assert_eq!(img.as_raw().as_slice(), frames.frame(i));
        }
    }
}
