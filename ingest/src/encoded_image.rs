//! PNG and JPEG frames: the header's size read (and bounded) before anything is
//! decoded into a buffer it sized, then the RGB.

use crate::bounds::rgb_frame_bytes;
use image::{ImageFormat, ImageReader};
use std::io::Cursor;

/// A decoded frame: its size and its packed RGB, row 0 first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Decoded {
    /// Height in pixels.
    pub height: usize,
    /// Width in pixels.
    pub width: usize,
    /// `height * width * 3` bytes.
    pub rgb: Vec<u8>,
}

/// Why a frame could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// Its header cannot be read (nor its format told).
    #[error("unreadable header: {0}")]
    Header(String),
    /// Its header declares a size no frame has.
    #[error(transparent)]
    Size(#[from] crate::bounds::SizeError),
    /// Its data does not decode.
    #[error("corrupt image: {0}")]
    Corrupt(String),
}

/// The reader of `bytes`, of `format` (guessed from the bytes when `None`).
fn reader(
    bytes: &[u8],
    format: Option<ImageFormat>,
) -> Result<ImageReader<Cursor<&[u8]>>, DecodeError> {
    let reader = ImageReader::new(Cursor::new(bytes));
    match format {
        Some(f) => Ok(reader_with(reader, f)),
        None => reader
            .with_guessed_format()
            .map_err(|e| DecodeError::Header(format!("cannot tell its format: {e}"))),
    }
}

fn reader_with(
    mut reader: ImageReader<Cursor<&[u8]>>,
    format: ImageFormat,
) -> ImageReader<Cursor<&[u8]>> {
    reader.set_format(format);
    reader
}

/// `(height, width)` as the header of `bytes` says, within the frame bounds.
pub fn header_size(
    bytes: &[u8],
    format: Option<ImageFormat>,
) -> Result<(usize, usize), DecodeError> {
    let (width, height) = reader(bytes, format)?
        .into_dimensions()
        .map_err(|e| DecodeError::Header(e.to_string()))?;
    rgb_frame_bytes(u64::from(height), u64::from(width))?;
    Ok((height as usize, width as usize))
}

/// `bytes` decoded to RGB, its header's size checked first.
pub fn decode_rgb(bytes: &[u8], format: Option<ImageFormat>) -> Result<Decoded, DecodeError> {
    let (height, width) = header_size(bytes, format)?;
    let img = reader(bytes, format)?
        .decode()
        .map_err(|e| DecodeError::Corrupt(e.to_string()))?
        .into_rgb8();
    Ok(Decoded {
        height,
        width,
        rgb: img.into_raw(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(width: u32, height: u32) -> Vec<u8> {
        let img = image::RgbImage::from_fn(width, height, |x, y| image::Rgb([x as u8, y as u8, 7]));
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), ImageFormat::Png)
            .unwrap();
        out
    }

    #[test]
    fn a_frame_decodes_and_a_lying_or_cut_header_is_refused() {
        let bytes = png(5, 3);
        let d = decode_rgb(&bytes, None).unwrap();
        assert_eq!((d.height, d.width, d.rgb.len()), (3, 5, 45));
        assert_eq!(header_size(&bytes, Some(ImageFormat::Png)).unwrap(), (3, 5));
        // A header claiming 100000 x 100000: refused before a buffer is sized.
        let mut lying = bytes.clone();
        lying[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        lying[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let e = decode_rgb(&lying, None).unwrap_err().to_string();
        assert!(
            e.contains("100000x100000") || e.contains("unreadable header"),
            "{e}"
        );
        let e = decode_rgb(&bytes[..bytes.len() / 2], None).unwrap_err();
        assert!(matches!(e, DecodeError::Corrupt(_)), "{e}");
    }
}
