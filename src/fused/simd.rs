//! Sixteen f32 elements (`SIMD_WIDTH`) - one tile column - as an explicit vector type per instruction set, so the
//! tile kernels compile to the vector code they are written as instead of whatever the
//! auto-vectoriser guesses. `Avx512` is one 512-bit register, `Avx2` two 256-bit ones, `Scalar`
//! a plain array (any target).
//!
//! Safety: the intrinsics need their instruction set. `Avx512` and `Avx2` values are only created
//! inside the entry points of `isa.rs`, which carry `#[target_feature]` and are only called after
//! `Isa::detect` found the features; every function here is `#[inline(always)]`, so it is compiled
//! into those entry points.

/// Elements per vector.
pub const SIMD_WIDTH: usize = 16;

/// The operations the tile kernels use.
pub trait Simd: Copy {
    type V: Copy;
    fn splat(x: f32) -> Self::V;
    fn load(x: &[f32; SIMD_WIDTH]) -> Self::V;
    fn store(v: Self::V, out: &mut [f32; SIMD_WIDTH]);
    fn add(a: Self::V, b: Self::V) -> Self::V;
    fn sub(a: Self::V, b: Self::V) -> Self::V;
    fn mul(a: Self::V, b: Self::V) -> Self::V;
    /// `a * b + c`, fused where the instruction set has it.
    fn mul_add(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    fn max(a: Self::V, b: Self::V) -> Self::V;
    fn min(a: Self::V, b: Self::V) -> Self::V;
    fn div(a: Self::V, b: Self::V) -> Self::V;
    fn sqrt(a: Self::V) -> Self::V;
    /// Round to the nearest integer (ties to even).
    fn round(a: Self::V) -> Self::V;
    /// `2^n` for integral `n` in [-126, 127].
    fn pow2(n: Self::V) -> Self::V;
    fn reduce_add(a: Self::V) -> f32;
    fn reduce_max(a: Self::V) -> f32;
    /// `[reduce_add(v[0]), .., reduce_add(v[3])]`, the four sums in one shuffle tree where the
    /// instruction set has one (the order of the additions is the instruction set's).
    #[inline(always)]
    fn reduce_add4(v: [Self::V; 4]) -> [f32; 4] {
        let [a, b, c, d] = v;
        [
            Self::reduce_add(a),
            Self::reduce_add(b),
            Self::reduce_add(c),
            Self::reduce_add(d),
        ]
    }
}

/// Plain arrays: correct on every target, vectorised as well as the compiler manages.
#[derive(Clone, Copy)]
pub struct Scalar;

macro_rules! elementwise {
    ($($a:ident),* => $e:expr) => {{
        let mut out = [0.0f32; SIMD_WIDTH];
        for i in 0..SIMD_WIDTH {
            $(let $a = $a[i];)*
            out[i] = $e;
        }
        out
    }};
}

impl Simd for Scalar {
    type V = [f32; SIMD_WIDTH];
    #[inline(always)]
    fn splat(x: f32) -> Self::V {
        [x; SIMD_WIDTH]
    }
    #[inline(always)]
    fn load(x: &[f32; SIMD_WIDTH]) -> Self::V {
        *x
    }
    #[inline(always)]
    fn store(v: Self::V, out: &mut [f32; SIMD_WIDTH]) {
        *out = v;
    }
    #[inline(always)]
    fn add(a: Self::V, b: Self::V) -> Self::V {
        elementwise!(a, b => a + b)
    }
    #[inline(always)]
    fn sub(a: Self::V, b: Self::V) -> Self::V {
        elementwise!(a, b => a - b)
    }
    #[inline(always)]
    fn mul(a: Self::V, b: Self::V) -> Self::V {
        elementwise!(a, b => a * b)
    }
    #[inline(always)]
    fn mul_add(a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        if cfg!(target_arch = "aarch64") {
            elementwise!(a, b, c => a.mul_add(b, c))
        } else {
            elementwise!(a, b, c => a * b + c)
        }
    }
    #[inline(always)]
    fn max(a: Self::V, b: Self::V) -> Self::V {
        elementwise!(a, b => a.max(b))
    }
    #[inline(always)]
    fn min(a: Self::V, b: Self::V) -> Self::V {
        elementwise!(a, b => a.min(b))
    }
    #[inline(always)]
    fn div(a: Self::V, b: Self::V) -> Self::V {
        elementwise!(a, b => a / b)
    }
    #[inline(always)]
    fn sqrt(a: Self::V) -> Self::V {
        elementwise!(a => a.sqrt())
    }
    #[inline(always)]
    fn round(a: Self::V) -> Self::V {
        // 1.5 * 2^23: adding and subtracting it rounds to the nearest integer, ties to even.
        elementwise!(a => (a + 12_582_912.0) - 12_582_912.0)
    }
    #[inline(always)]
    fn pow2(n: Self::V) -> Self::V {
        elementwise!(n => f32::from_bits(((n as i32 + 127) as u32) << 23))
    }
    #[inline(always)]
    fn reduce_add(a: Self::V) -> f32 {
        a.iter().sum()
    }
    #[inline(always)]
    fn reduce_max(a: Self::V) -> f32 {
        a.iter().copied().fold(f32::NEG_INFINITY, f32::max)
    }
}

#[cfg(target_arch = "x86_64")]
pub use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{SIMD_WIDTH, Simd};
    use std::arch::x86_64::*;

    /// One 512-bit register (AVX-512F).
    #[derive(Clone, Copy)]
    pub struct Avx512;

    // SAFETY (every block below): see the module header - only compiled into, and run from,
    // entry points that enable and have checked AVX-512F.
    impl Simd for Avx512 {
        type V = __m512;
        #[inline(always)]
        fn splat(x: f32) -> __m512 {
            unsafe { _mm512_set1_ps(x) }
        }
        #[inline(always)]
        fn load(x: &[f32; SIMD_WIDTH]) -> __m512 {
            unsafe { _mm512_loadu_ps(x.as_ptr()) }
        }
        #[inline(always)]
        fn store(v: __m512, out: &mut [f32; SIMD_WIDTH]) {
            unsafe { _mm512_storeu_ps(out.as_mut_ptr(), v) }
        }
        #[inline(always)]
        fn add(a: __m512, b: __m512) -> __m512 {
            unsafe { _mm512_add_ps(a, b) }
        }
        #[inline(always)]
        fn sub(a: __m512, b: __m512) -> __m512 {
            unsafe { _mm512_sub_ps(a, b) }
        }
        #[inline(always)]
        fn mul(a: __m512, b: __m512) -> __m512 {
            unsafe { _mm512_mul_ps(a, b) }
        }
        #[inline(always)]
        fn mul_add(a: __m512, b: __m512, c: __m512) -> __m512 {
            unsafe { _mm512_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        fn max(a: __m512, b: __m512) -> __m512 {
            unsafe { _mm512_max_ps(a, b) }
        }
        #[inline(always)]
        fn min(a: __m512, b: __m512) -> __m512 {
            unsafe { _mm512_min_ps(a, b) }
        }
        #[inline(always)]
        fn div(a: __m512, b: __m512) -> __m512 {
            unsafe { _mm512_div_ps(a, b) }
        }
        #[inline(always)]
        fn sqrt(a: __m512) -> __m512 {
            unsafe { _mm512_sqrt_ps(a) }
        }
        #[inline(always)]
        fn round(a: __m512) -> __m512 {
            unsafe { _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
        }
        #[inline(always)]
        fn pow2(n: __m512) -> __m512 {
            unsafe {
                let e = _mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127));
                _mm512_castsi512_ps(_mm512_slli_epi32::<23>(e))
            }
        }
        #[inline(always)]
        fn reduce_add(a: __m512) -> f32 {
            unsafe { _mm512_reduce_add_ps(a) }
        }
        #[inline(always)]
        fn reduce_max(a: __m512) -> f32 {
            unsafe { _mm512_reduce_max_ps(a) }
        }
    }

    /// Two 256-bit registers (AVX2 + FMA).
    #[derive(Clone, Copy)]
    pub struct Avx2;

    type Pair = (__m256, __m256);

    macro_rules! both {
        ($f:ident, $a:expr, $b:expr) => {
            unsafe { ($f($a.0, $b.0), $f($a.1, $b.1)) }
        };
    }

    // SAFETY (every block below): see the module header - only compiled into, and run from,
    // entry points that enable and have checked AVX2 and FMA.
    impl Simd for Avx2 {
        type V = Pair;
        #[inline(always)]
        fn splat(x: f32) -> Pair {
            unsafe { (_mm256_set1_ps(x), _mm256_set1_ps(x)) }
        }
        #[inline(always)]
        fn load(x: &[f32; SIMD_WIDTH]) -> Pair {
            unsafe {
                (
                    _mm256_loadu_ps(x.as_ptr()),
                    _mm256_loadu_ps(x.as_ptr().add(8)),
                )
            }
        }
        #[inline(always)]
        fn store(v: Pair, out: &mut [f32; SIMD_WIDTH]) {
            unsafe {
                _mm256_storeu_ps(out.as_mut_ptr(), v.0);
                _mm256_storeu_ps(out.as_mut_ptr().add(8), v.1);
            }
        }
        #[inline(always)]
        fn add(a: Pair, b: Pair) -> Pair {
            both!(_mm256_add_ps, a, b)
        }
        #[inline(always)]
        fn sub(a: Pair, b: Pair) -> Pair {
            both!(_mm256_sub_ps, a, b)
        }
        #[inline(always)]
        fn mul(a: Pair, b: Pair) -> Pair {
            both!(_mm256_mul_ps, a, b)
        }
        #[inline(always)]
        fn mul_add(a: Pair, b: Pair, c: Pair) -> Pair {
            unsafe {
                (
                    _mm256_fmadd_ps(a.0, b.0, c.0),
                    _mm256_fmadd_ps(a.1, b.1, c.1),
                )
            }
        }
        #[inline(always)]
        fn max(a: Pair, b: Pair) -> Pair {
            both!(_mm256_max_ps, a, b)
        }
        #[inline(always)]
        fn min(a: Pair, b: Pair) -> Pair {
            both!(_mm256_min_ps, a, b)
        }
        #[inline(always)]
        fn div(a: Pair, b: Pair) -> Pair {
            both!(_mm256_div_ps, a, b)
        }
        #[inline(always)]
        fn sqrt(a: Pair) -> Pair {
            unsafe { (_mm256_sqrt_ps(a.0), _mm256_sqrt_ps(a.1)) }
        }
        #[inline(always)]
        fn round(a: Pair) -> Pair {
            const MODE: i32 = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;
            unsafe { (_mm256_round_ps::<MODE>(a.0), _mm256_round_ps::<MODE>(a.1)) }
        }
        #[inline(always)]
        fn pow2(n: Pair) -> Pair {
            unsafe {
                let bias = _mm256_set1_epi32(127);
                let e0 = _mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvtps_epi32(n.0), bias));
                let e1 = _mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvtps_epi32(n.1), bias));
                (_mm256_castsi256_ps(e0), _mm256_castsi256_ps(e1))
            }
        }
        #[inline(always)]
        fn reduce_add(a: Pair) -> f32 {
            // 16 -> 8 -> 4 -> 2 -> 1 lanes by shuffles: no trip through memory.
            unsafe {
                let v = _mm256_add_ps(a.0, a.1);
                let v = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
                let v = _mm_add_ps(v, _mm_movehl_ps(v, v));
                _mm_cvtss_f32(_mm_add_ss(v, _mm_movehdup_ps(v)))
            }
        }
        #[inline(always)]
        fn reduce_max(a: Pair) -> f32 {
            unsafe {
                let v = _mm256_max_ps(a.0, a.1);
                let v = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
                let v = _mm_max_ps(v, _mm_movehl_ps(v, v));
                _mm_cvtss_f32(_mm_max_ss(v, _mm_movehdup_ps(v)))
            }
        }
        #[inline(always)]
        fn reduce_add4(v: [Pair; 4]) -> [f32; 4] {
            // Each pair folded to 8 lanes, then horizontal adds pairwise: lanes 0..4 of the
            // last hold the low halves' sums of v[0..4], lanes 4..8 the high halves'.
            unsafe {
                // No closures here: they would not inherit the entry point's instruction set.
                let [a, b, c, d] = [
                    _mm256_add_ps(v[0].0, v[0].1),
                    _mm256_add_ps(v[1].0, v[1].1),
                    _mm256_add_ps(v[2].0, v[2].1),
                    _mm256_add_ps(v[3].0, v[3].1),
                ];
                let abcd = _mm256_hadd_ps(_mm256_hadd_ps(a, b), _mm256_hadd_ps(c, d));
                let sums = _mm_add_ps(
                    _mm256_castps256_ps128(abcd),
                    _mm256_extractf128_ps::<1>(abcd),
                );
                let mut out = [0.0f32; 4];
                _mm_storeu_ps(out.as_mut_ptr(), sums);
                out
            }
        }
    }
}
