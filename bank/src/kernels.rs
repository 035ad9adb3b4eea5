//! Scoring kernels: one query against a run of keys, f32 or f16 keys, with AVX2 +
//! FMA (+ F16C) when the CPU has them (checked at run time) and portable code
//! otherwise. Batches of queries go through `matrixmultiply`'s SGEMM instead.

use half::f16;

/// Scores `out[j] = q . keys[j]` for the `out.len()` keys of `dim` f32 values.
pub fn dots_f32(q: &[f32], keys: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports the features the function is compiled for.
        unsafe { x86::dots_f32(q, keys, out) };
        return;
    }
    portable_dots(q, keys, out, |v: &f32| *v);
}

/// Scores `out[j] = q . keys[j]` for keys stored as f16.
pub fn dots_f16(q: &[f32], keys: &[f16], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2")
        && is_x86_feature_detected!("fma")
        && is_x86_feature_detected!("f16c")
    {
        // SAFETY: as above.
        unsafe { x86::dots_f16(q, keys, out) };
        return;
    }
    portable_dots(q, keys, out, |v: &f16| v.to_f32());
}

fn portable_dots<T>(q: &[f32], keys: &[T], out: &mut [f32], f: impl Fn(&T) -> f32) {
    let dim = q.len();
    for (o, k) in out.iter_mut().zip(keys.chunks_exact(dim)) {
        let mut acc = [0f32; 8];
        let (qc, qr) = q.split_at(dim - dim % 8);
        let (kc, kr) = k.split_at(dim - dim % 8);
        for (a, b) in qc.chunks_exact(8).zip(kc.chunks_exact(8)) {
            for l in 0..8 {
                acc[l] += a[l] * f(&b[l]);
            }
        }
        let mut s: f32 = acc.iter().sum();
        for (a, b) in qr.iter().zip(kr) {
            s += a * f(b);
        }
        *o = s;
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use half::f16;
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx2,fma")]
    unsafe fn hsum(v: __m256) -> f32 {
        let lo = _mm256_castps256_ps128(v);
        let hi = _mm256_extractf128_ps(v, 1);
        let s = _mm_add_ps(lo, hi);
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
        _mm_cvtss_f32(s)
    }

    /// # Safety
    /// Needs AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dots_f32(q: &[f32], keys: &[f32], out: &mut [f32]) {
        let dim = q.len();
        let main = dim - dim % 32;
        for (j, o) in out.iter_mut().enumerate() {
            let k = &keys[j * dim..(j + 1) * dim];
            let (mut a0, mut a1, mut a2, mut a3) = (
                _mm256_setzero_ps(),
                _mm256_setzero_ps(),
                _mm256_setzero_ps(),
                _mm256_setzero_ps(),
            );
            let mut i = 0;
            while i < main {
                let qp = q.as_ptr().add(i);
                let kp = k.as_ptr().add(i);
                a0 = _mm256_fmadd_ps(_mm256_loadu_ps(qp), _mm256_loadu_ps(kp), a0);
                a1 = _mm256_fmadd_ps(_mm256_loadu_ps(qp.add(8)), _mm256_loadu_ps(kp.add(8)), a1);
                a2 = _mm256_fmadd_ps(_mm256_loadu_ps(qp.add(16)), _mm256_loadu_ps(kp.add(16)), a2);
                a3 = _mm256_fmadd_ps(_mm256_loadu_ps(qp.add(24)), _mm256_loadu_ps(kp.add(24)), a3);
                i += 32;
            }
            let mut s = hsum(_mm256_add_ps(_mm256_add_ps(a0, a1), _mm256_add_ps(a2, a3)));
            while i < dim {
                s += q[i] * k[i];
                i += 1;
            }
            *o = s;
        }
    }

    /// # Safety
    /// Needs AVX2, FMA and F16C.
    #[target_feature(enable = "avx2,fma,f16c")]
    pub unsafe fn dots_f16(q: &[f32], keys: &[f16], out: &mut [f32]) {
        let dim = q.len();
        let main = dim - dim % 32;
        for (j, o) in out.iter_mut().enumerate() {
            let k = &keys[j * dim..(j + 1) * dim];
            let kp0 = k.as_ptr() as *const __m128i;
            let (mut a0, mut a1, mut a2, mut a3) = (
                _mm256_setzero_ps(),
                _mm256_setzero_ps(),
                _mm256_setzero_ps(),
                _mm256_setzero_ps(),
            );
            let mut i = 0;
            while i < main {
                let qp = q.as_ptr().add(i);
                let kp = kp0.add(i / 8);
                a0 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(qp),
                    _mm256_cvtph_ps(_mm_loadu_si128(kp)),
                    a0,
                );
                a1 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(qp.add(8)),
                    _mm256_cvtph_ps(_mm_loadu_si128(kp.add(1))),
                    a1,
                );
                a2 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(qp.add(16)),
                    _mm256_cvtph_ps(_mm_loadu_si128(kp.add(2))),
                    a2,
                );
                a3 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(qp.add(24)),
                    _mm256_cvtph_ps(_mm_loadu_si128(kp.add(3))),
                    a3,
                );
                i += 32;
            }
            let mut s = hsum(_mm256_add_ps(_mm256_add_ps(a0, a1), _mm256_add_ps(a2, a3)));
            while i < dim {
                s += q[i] * k[i].to_f32();
                i += 1;
            }
            *o = s;
        }
    }
}

/// `c (m x n) = a (m x dim, row-major) . keys (n x dim, row-major)^T` with SGEMM.
pub fn scores_block(a: &[f32], m: usize, keys: &[f32], n: usize, dim: usize, c: &mut [f32]) {
    assert!(a.len() >= m * dim && keys.len() >= n * dim && c.len() >= m * n);
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the slices hold the m x dim, n x dim and m x n elements the strides
    // address (checked above).
    unsafe {
        matrixmultiply::sgemm(
            m,
            dim,
            n,
            1.0,
            a.as_ptr(),
            dim as isize,
            1,
            keys.as_ptr(),
            1,
            dim as isize,
            0.0,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_agree_with_a_plain_dot_product() {
        for dim in [1usize, 7, 32, 33, 768] {
            let q: Vec<f32> = (0..dim)
                .map(|i| ((i * 7 % 13) as f32 - 6.0) / 10.0)
                .collect();
            let keys: Vec<f32> = (0..5 * dim)
                .map(|i| ((i * 3 % 11) as f32 - 5.0) / 10.0)
                .collect();
            let want: Vec<f32> = keys
                .chunks(dim)
                .map(|k| {
                    q.iter()
                        .zip(k)
                        .map(|(a, b)| (*a as f64) * (*b as f64))
                        .sum::<f64>() as f32
                })
                .collect();
            let mut got = vec![0f32; 5];
            dots_f32(&q, &keys, &mut got);
            let mut port = vec![0f32; 5];
            portable_dots(&q, &keys, &mut port, |v: &f32| *v);
            let h: Vec<f16> = keys.iter().map(|v| f16::from_f32(*v)).collect();
            let mut got16 = vec![0f32; 5];
            dots_f16(&q, &h, &mut got16);
            let mut gemm = vec![0f32; 5];
            scores_block(&q, 1, &keys, 5, dim, &mut gemm);
            for j in 0..5 {
                let tol = 1e-4 * dim as f32;
                assert!((got[j] - want[j]).abs() < tol, "{dim} {got:?} {want:?}");
                assert!((port[j] - want[j]).abs() < tol);
                assert!((gemm[j] - want[j]).abs() < tol);
                // Keys here are multiples of 0.1: f16 rounding is < 2^-11 relative.
                assert!((got16[j] - want[j]).abs() < 1e-3 * dim as f32);
            }
        }
    }
}
