//! Area (box-filter) resampling weights: each output cell is the exact mean of the
//! source pixels it covers, fractional overlaps weighted by their share.

/// For each of `dst` output cells along an axis of `src` pixels, the covered source
/// indices with their weights (weights of one cell sum to 1).
pub fn area_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|o| {
            let lo = o as f64 * scale;
            let hi = (o + 1) as f64 * scale;
            let mut cell = Vec::new();
            let mut i = lo.floor() as usize;
            while (i as f64) < hi && i < src {
                let overlap = (hi.min(i as f64 + 1.0) - lo.max(i as f64)).max(0.0);
                if overlap > 0.0 {
                    cell.push((i, (overlap / scale) as f32));
                }
                i += 1;
            }
            cell
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn integer_factor_is_plain_block_mean() {
        let w = area_weights(8, 2);
        assert_eq!(w[0], (0..4).map(|i| (i, 0.25)).collect::<Vec<_>>());
        assert_eq!(w[1][0].0, 4);
    }

    proptest! {
        #[test]
        fn weights_cover_every_source_pixel_once(src in 1usize..300, dst in 1usize..64) {
            let w = area_weights(src, dst);
            let mut per_src = vec![0f64; src];
            for cell in &w {
                let sum: f64 = cell.iter().map(|(_, x)| *x as f64).sum();
                prop_assert!((sum - 1.0).abs() < 1e-5);
                for (i, x) in cell {
                    per_src[*i] += *x as f64;
                }
            }
            let expect = dst as f64 / src as f64;
            for s in per_src {
                prop_assert!((s - expect).abs() < 1e-5);
            }
        }
    }
}
