//! Frames as stored (raw HxWx3 uint8, in the episode's convention) and the one
//! orientation rule every encoder applies.

use serde::{Deserialize, Serialize};

/// Row order an encoder wants its input in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Orientation {
    /// Top row first, as a person sees the scene (the store's convention for models).
    #[default]
    Upright,
    /// Bottom row first, as LIBERO/OpenGL renders store them.
    BottomUp,
}

/// One stored frame: `height * width * 3` bytes, rows bottom-up when `bottom_up`.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Interleaved RGB bytes.
    pub pixels: &'a [u8],
    /// Height in pixels (rows).
    pub height: usize,
    /// Width in pixels (columns).
    pub width: usize,
    /// Whether the first stored row is the bottom of the image (`opengl` convention).
    pub bottom_up: bool,
}

impl Frame<'_> {
    /// Whether the byte length matches `height * width * 3`.
    pub fn is_consistent(&self) -> bool {
        self.pixels.len() == self.height * self.width * 3 && self.height > 0 && self.width > 0
    }

    /// Row `y` of the image in orientation `want` (row 0 is the first row there).
    pub fn row(&self, y: usize, want: Orientation) -> &[u8] {
        let flip = self.bottom_up != (want == Orientation::BottomUp);
        let stored = if flip { self.height - 1 - y } else { y };
        let w = self.width * 3;
        &self.pixels[stored * w..(stored + 1) * w]
    }
}

/// Whether frames in `image_convention` are stored bottom-up.
pub fn is_bottom_up(image_convention: &str) -> bool {
    image_convention == "opengl"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_flip_only_when_conventions_differ() {
        // 2x1 image: stored row 0 is red, row 1 is blue.
        let px = [255, 0, 0, 0, 0, 255];
        let f = Frame {
            pixels: &px,
            height: 2,
            width: 1,
            bottom_up: true,
        };
        assert!(f.is_consistent());
        assert_eq!(f.row(0, Orientation::Upright), &[0, 0, 255]);
        assert_eq!(f.row(0, Orientation::BottomUp), &[255, 0, 0]);
        let up = Frame {
            bottom_up: false,
            ..f
        };
        assert_eq!(up.row(0, Orientation::Upright), &[255, 0, 0]);
        assert!(is_bottom_up("opengl") && !is_bottom_up("upright"));
    }
}
