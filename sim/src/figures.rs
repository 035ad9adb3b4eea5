//! Pictures of an evaluation: a PNG strip of frames per task, and an animated GIF
//! of one episode. Frames arrive bottom-up (as the simulator renders them) and are
//! drawn upright.

use crate::env::Frame;
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, ImageBuffer, Rgb, RgbImage, RgbaImage};
use std::io::Cursor;

/// Frames a strip shows, evenly spaced over the episode.
pub const STRIP_FRAMES: usize = 8;

/// The frame upright, as an image.
fn upright(f: &Frame) -> RgbImage {
    let (w, h) = (f.width as u32, f.height as u32);
    let row = f.width * 3;
    ImageBuffer::from_fn(w, h, |x, y| {
        let stored = (h - 1 - y) as usize;
        let i = stored * row + x as usize * 3;
        Rgb([f.pixels[i], f.pixels[i + 1], f.pixels[i + 2]])
    })
}

/// [`STRIP_FRAMES`] frames spread evenly over `frames` (first and last included),
/// side by side, as PNG bytes. `None` when there is no frame.
pub fn strip_png(frames: &[Frame]) -> Option<Vec<u8>> {
    let first = frames.first()?;
    let n = STRIP_FRAMES.min(frames.len());
    let picks: Vec<usize> = (0..n)
        .map(|i| {
            if n == 1 {
                0
            } else {
                i * (frames.len() - 1) / (n - 1)
            }
        })
        .collect();
    let (w, h) = (first.width as u32, first.height as u32);
    let gap = 2;
    let mut out = RgbImage::from_pixel(n as u32 * (w + gap) - gap, h, Rgb([255, 255, 255]));
    for (k, &i) in picks.iter().enumerate() {
        image::imageops::replace(
            &mut out,
            &upright(&frames[i]),
            (k as u32 * (w + gap)) as i64,
            0,
        );
    }
    let mut bytes = Vec::new();
    out.write_to(&mut Cursor::new(&mut bytes), image::ImageFormat::Png)
        .ok()?;
    Some(bytes)
}

/// Every frame as an animated GIF at the control rate (20 Hz), looping.
pub fn episode_gif(frames: &[Frame]) -> Option<Vec<u8>> {
    frames.first()?;
    let mut bytes = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut bytes, 10);
        enc.set_repeat(Repeat::Infinite).ok()?;
        let gif_frames = frames.iter().map(|f| {
            let rgba: RgbaImage = image::DynamicImage::ImageRgb8(upright(f)).to_rgba8();
            image::Frame::from_parts(rgba, 0, 0, Delay::from_numer_denom_ms(50, 1))
        });
        enc.encode_frames(gif_frames).ok()?;
    }
    Some(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(v: u8) -> Frame {
        // 2x2, bottom row red, top row of value v.
        Frame {
            height: 2,
            width: 2,
            pixels: vec![255, 0, 0, 255, 0, 0, v, v, v, v, v, v],
        }
    }

    #[test]
    fn strips_are_upright_and_gifs_decode() {
        let frames: Vec<Frame> = (0..20).map(|i| frame(i * 10)).collect();
        let png = strip_png(&frames).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (8 * 2 + 7 * 2, 2));
        assert_eq!(img.get_pixel(0, 1), &Rgb([255, 0, 0]), "bottom row is red");
        assert_eq!(img.get_pixel(0, 0), &Rgb([0, 0, 0]), "first frame's top");
        assert_eq!(
            img.get_pixel(28, 0),
            &Rgb([190, 190, 190]),
            "last frame's top"
        );
        let gif = episode_gif(&frames).unwrap();
        assert_eq!(&gif[..3], b"GIF");
        assert!(strip_png(&[]).is_none());
    }
}
