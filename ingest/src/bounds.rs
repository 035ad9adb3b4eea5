//! Bounds on the sizes a source's header declares, checked before anything is
//! allocated from them: a frame's sides, a vector's width, a declared amount of
//! data against the bytes of the file that claims to hold it. A header that lies
//! is refused by name instead of aborting the run on an allocation.

/// The longest frame side read, in pixels (8K video is 7,680 wide).
pub const MAX_FRAME_SIDE: u64 = 16_384;

/// The widest vector feature read (a state, an action), in values.
pub const MAX_VECTOR_WIDTH: u64 = 65_536;

/// The most that one byte of a file can stand for once decompressed: deflate's
/// limit (a 258-byte match coded in two bits and a bit, 1032:1), the largest
/// of the codecs HDF5 and Parquet sources use here.
pub const MAX_EXPANSION: u64 = 1032;

/// A size a header declares that no real source has.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SizeError {
    /// A frame side of 0 or over [`MAX_FRAME_SIDE`].
    #[error("a {height}x{width} frame: each side must be 1 to {MAX_FRAME_SIDE} pixels")]
    FrameSide {
        /// Declared height.
        height: u64,
        /// Declared width.
        width: u64,
    },
    /// A vector of 0 or over [`MAX_VECTOR_WIDTH`] values.
    #[error("{width} values: a vector must have 1 to {MAX_VECTOR_WIDTH}")]
    VectorWidth {
        /// Declared width.
        width: u64,
    },
    /// More data than the file holding it could decompress to.
    #[error("declares {declared} bytes of data, more than its {file} bytes of file could hold ({MAX_EXPANSION}:1 at most)")]
    MoreThanTheFile {
        /// Bytes the header declares.
        declared: u128,
        /// Bytes of the file.
        file: u64,
    },
}

/// Bytes of one packed RGB frame of `height` x `width`, both sides checked.
pub fn rgb_frame_bytes(height: u64, width: u64) -> Result<usize, SizeError> {
    if !(1..=MAX_FRAME_SIDE).contains(&height) || !(1..=MAX_FRAME_SIDE).contains(&width) {
        return Err(SizeError::FrameSide { height, width });
    }
    // At most 16384² x 3 = 768 MiB: fits a usize on every target this builds for.
    Ok((height * width * 3) as usize)
}

/// `width` as a vector width, checked.
pub fn vector_width(width: u64) -> Result<usize, SizeError> {
    match width {
        1..=MAX_VECTOR_WIDTH => Ok(width as usize),
        _ => Err(SizeError::VectorWidth { width }),
    }
}

/// Checks that `shape` of `element` bytes each (a dataset's declared extent) is
/// data that a file of `file` bytes can hold; returns its bytes.
pub fn declared_bytes(shape: &[usize], element: usize, file: u64) -> Result<usize, SizeError> {
    let declared = shape
        .iter()
        .fold(element as u128, |n, d| n.saturating_mul(*d as u128));
    let most = u128::from(file.max(1)) * u128::from(MAX_EXPANSION);
    match usize::try_from(declared) {
        Ok(bytes) if declared <= most => Ok(bytes),
        _ => Err(SizeError::MoreThanTheFile { declared, file }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn sides_out_of_range_are_refused() {
        assert_eq!(rgb_frame_bytes(128, 128), Ok(128 * 128 * 3));
        for (h, w) in [
            (0, 8),
            (8, 0),
            (100_000, 100_000),
            (4_611_686_018_427_387_904, 1),
        ] {
            let e = rgb_frame_bytes(h, w).unwrap_err();
            assert!(e.to_string().contains(&format!("{h}x{w}")), "{e}");
        }
        assert!(vector_width(0).is_err() && vector_width(1 << 40).is_err());
    }

    proptest! {
        #[test]
        fn declared_bytes_never_overflow_and_bound_by_the_file(
            shape in proptest::collection::vec(0usize..usize::MAX, 0..5),
            element in 1usize..16,
            file in 0u64..u64::MAX,
        ) {
            match declared_bytes(&shape, element, file) {
                Ok(bytes) => {
                    let product = match shape.contains(&0) {
                        true => Some(0),
                        false => shape.iter().try_fold(element as u128, |n, d| n.checked_mul(*d as u128)),
                    };
                    let product = product.expect("an accepted size does not overflow");
                    prop_assert_eq!(bytes as u128, product);
                    prop_assert!(product <= u128::from(file.max(1)) * u128::from(MAX_EXPANSION));
                }
                Err(SizeError::MoreThanTheFile { declared, .. }) => {
                    prop_assert!(declared > u128::from(file.max(1)) * u128::from(MAX_EXPANSION)
                        || declared > usize::MAX as u128);
                }
                Err(e) => prop_assert!(false, "{e}"),
            }
        }
    }
}
