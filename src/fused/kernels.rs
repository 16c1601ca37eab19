//! Per-vector kernels of the fused CPU path (the per-anchor and per-mode layers): matrix-vector
//! products against input-major weights (`[in][out]`), row LayerNorm, dot products with
//! vectorisable partial sums. Everything here is `#[inline(always)]` so it is
//! compiled with the instruction set of the entry point that calls it (see `isa.rs`).
//!
//! `FMA` selects fused multiply-add (on machines that have it) or a separate multiply and add.

use crate::model::LAYER_NORM_EPS;

/// Width of every hidden vector.
pub const W: usize = 64;

#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// `y = b + x · Wt` for one vector, `Wt` input-major `[x.len()][y.len()]`.
#[inline(always)]
pub fn matvec<const FMA: bool>(wt: &[f32], bias: &[f32], x: &[f32], y: &mut [f32]) {
    let out = y.len();
    y.copy_from_slice(bias);
    for (k, &xk) in x.iter().enumerate() {
        let row = &wt[k * out..(k + 1) * out];
        for (yo, &w) in y.iter_mut().zip(row) {
            *yo = madd::<FMA>(xk, w, *yo);
        }
    }
}

/// Lanes of the partial sums in reductions: wide enough for one AVX-512 register, so the
/// compiler can vectorise sums it may not reorder.
const LANES: usize = 16;

/// Adds the upper half of `part` onto the lower half until one value is left: a fixed tree the
/// compiler turns into vector shuffles.
#[inline(always)]
fn reduce(mut part: [f32; LANES]) -> f32 {
    let mut n = LANES;
    while n > 1 {
        n /= 2;
        for i in 0..n {
            part[i] += part[i + n];
        }
    }
    part[0]
}

/// Sum of a 64-wide row, as `LANES` interleaved partial sums.
#[inline(always)]
pub fn sum_row(x: &[f32; W]) -> f32 {
    let mut part = [0.0f32; LANES];
    for c in 0..W / LANES {
        for i in 0..LANES {
            part[i] += x[c * LANES + i];
        }
    }
    reduce(part)
}

/// `a . b` of two 64-wide rows, as `LANES` interleaved partial sums.
#[inline(always)]
pub fn dot_row<const FMA: bool>(a: &[f32], b: &[f32]) -> f32 {
    let (Ok(a), Ok(b)) = (<&[f32; W]>::try_from(&a[..W]), <&[f32; W]>::try_from(&b[..W])) else {
        return 0.0;
    };
    let mut part = [0.0f32; LANES];
    for c in 0..W / LANES {
        for i in 0..LANES {
            part[i] = madd::<FMA>(a[c * LANES + i], b[c * LANES + i], part[i]);
        }
    }
    reduce(part)
}

/// LayerNorm of one 64-wide row in place, with biased variance.
#[inline(always)]
pub fn layer_norm_row(x: &mut [f32], gamma: &[f32], beta: &[f32]) {
    let x: &mut [f32; W] = match x.try_into() {
        Ok(row) => row,
        Err(_) => return,
    };
    let mean = sum_row(x) / W as f32;
    let mut centred = [0.0f32; W];
    for j in 0..W {
        let d = x[j] - mean;
        centred[j] = d * d;
    }
    let inv = 1.0 / (sum_row(&centred) / W as f32 + LAYER_NORM_EPS).sqrt();
    for j in 0..W {
        x[j] = (x[j] - mean) * inv * gamma[j] + beta[j];
    }
}

/// `max(x, 0)` in place.
#[inline(always)]
pub fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matvec_is_bias_plus_product() {
        let wt: Vec<f32> = (0..3 * 2).map(|i| i as f32).collect(); // [3][2]
        let mut y = [0.0; 2];
        matvec::<false>(&wt, &[1.0, -1.0], &[1.0, 2.0, 3.0], &mut y);
        assert_eq!(y, [1.0 + 0.0 + 4.0 + 12.0, -1.0 + 1.0 + 6.0 + 15.0]);
    }
}
