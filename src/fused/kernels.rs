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
pub fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Output columns `matvec` accumulates at once: four partial sums of 16 are eight AVX2
/// registers (64 would be 32 and spill).
const MATVEC_BLOCK: usize = 16;

/// `y = b + x · Wt` for one vector, `Wt` input-major `[x.len()][y.len()]`. Outputs are taken
/// `MATVEC_BLOCK` at a time into local accumulators the compiler keeps in registers, and
/// consecutive inputs go to four independent partial sums: one chain of dependent multiply-adds
/// per output would leave the FMA units waiting on their latency.
#[inline(always)]
pub fn matvec<const FMA: bool>(wt: &[f32], bias: &[f32], x: &[f32], y: &mut [f32]) {
    const B: usize = MATVEC_BLOCK;
    let out = y.len();
    let mut first = 0;
    while first + B <= out {
        let row = |k: usize| -> &[f32; B] {
            wt[k * out + first..k * out + first + B]
                .try_into()
                .unwrap_or(&[0.0; B])
        };
        let mut a0 = [0.0f32; B];
        a0.copy_from_slice(&bias[first..first + B]);
        let (mut a1, mut a2, mut a3) = ([0.0f32; B], [0.0f32; B], [0.0f32; B]);
        let mut k = 0;
        while k + 4 <= x.len() {
            let (r0, r1, r2, r3) = (row(k), row(k + 1), row(k + 2), row(k + 3));
            let (x0, x1, x2, x3) = (x[k], x[k + 1], x[k + 2], x[k + 3]);
            for j in 0..B {
                a0[j] = madd::<FMA>(x0, r0[j], a0[j]);
                a1[j] = madd::<FMA>(x1, r1[j], a1[j]);
                a2[j] = madd::<FMA>(x2, r2[j], a2[j]);
                a3[j] = madd::<FMA>(x3, r3[j], a3[j]);
            }
            k += 4;
        }
        while k < x.len() {
            let r = row(k);
            for j in 0..B {
                a0[j] = madd::<FMA>(x[k], r[j], a0[j]);
            }
            k += 1;
        }
        for j in 0..B {
            y[first + j] = (a0[j] + a1[j]) + (a2[j] + a3[j]);
        }
        first += B;
    }
    if first < out {
        let tail = &mut y[first..];
        tail.copy_from_slice(&bias[first..]);
        for (k, &xk) in x.iter().enumerate() {
            let row = &wt[k * out + first..(k + 1) * out];
            for (yo, &w) in tail.iter_mut().zip(row) {
                *yo = madd::<FMA>(xk, w, *yo);
            }
        }
    }
}

/// `y[r] = b + x[r] · Wt` for every row of row-major `x` `[rows][in]` into `y` `[rows][out]`.
/// Rows go six at a time, so each weight row read from cache serves six products: where the
/// instruction set has 32 vector registers (`OB` >= 16, as for the tile products) 64 output
/// columns at once (24 accumulators of 16 elements), with 16 registers (AVX2) 16 columns (12
/// accumulators of 8). Every output's sum runs over the inputs in order either way.
#[inline(always)]
pub fn matmul<const FMA: bool, const OB: usize>(
    wt: &[f32],
    bias: &[f32],
    x: &[f32],
    y: &mut [f32],
) {
    if OB >= 16 {
        matmul_blocked::<FMA, W>(wt, bias, x, y);
    } else {
        matmul_blocked::<FMA, 16>(wt, bias, x, y);
    }
}

/// `matmul` with `OW` output columns per block.
#[inline(always)]
fn matmul_blocked<const FMA: bool, const OW: usize>(
    wt: &[f32],
    bias: &[f32],
    x: &[f32],
    y: &mut [f32],
) {
    let (inputs, outputs) = (wt.len() / bias.len().max(1), bias.len());
    let rows = if inputs == 0 { 0 } else { x.len() / inputs };
    let mut r = 0;
    while r + 6 <= rows {
        rows_block::<FMA, 6, OW>(
            wt,
            bias,
            &x[r * inputs..],
            inputs,
            &mut y[r * outputs..],
            outputs,
        );
        r += 6;
    }
    while r < rows {
        let (xr, yr) = (&x[r * inputs..], &mut y[r * outputs..]);
        match rows - r {
            1 => rows_block::<FMA, 1, OW>(wt, bias, xr, inputs, yr, outputs),
            2 => rows_block::<FMA, 2, OW>(wt, bias, xr, inputs, yr, outputs),
            _ => rows_block::<FMA, 3, OW>(wt, bias, xr, inputs, yr, outputs),
        }
        r += (rows - r).min(3);
    }
}

/// `R` rows of `matmul`, `OW` output columns at a time.
#[inline(always)]
fn rows_block<const FMA: bool, const R: usize, const OW: usize>(
    wt: &[f32],
    bias: &[f32],
    x: &[f32],
    inputs: usize,
    y: &mut [f32],
    outputs: usize,
) {
    let mut first = 0;
    while first + OW <= outputs {
        let mut acc = [[0.0f32; OW]; R];
        for a in acc.iter_mut() {
            a.copy_from_slice(&bias[first..first + OW]);
        }
        for k in 0..inputs {
            let row: &[f32; OW] = wt[k * outputs + first..k * outputs + first + OW]
                .try_into()
                .unwrap_or(&[0.0; OW]);
            for (i, a) in acc.iter_mut().enumerate() {
                let xk = x[i * inputs + k];
                for j in 0..OW {
                    a[j] = madd::<FMA>(xk, row[j], a[j]);
                }
            }
        }
        for (i, a) in acc.iter().enumerate() {
            y[i * outputs + first..i * outputs + first + OW].copy_from_slice(a);
        }
        first += OW;
    }
    if first < outputs {
        for i in 0..R {
            let tail = &mut y[i * outputs + first..(i + 1) * outputs];
            tail.copy_from_slice(&bias[first..]);
            for k in 0..inputs {
                let xk = x[i * inputs + k];
                for (yo, &w) in tail
                    .iter_mut()
                    .zip(&wt[k * outputs + first..(k + 1) * outputs])
                {
                    *yo = madd::<FMA>(xk, w, *yo);
                }
            }
        }
    }
}

/// Elements of the partial sums in reductions: wide enough for one AVX-512 register, so the
/// compiler can vectorise sums it may not reorder.
const SIMD_WIDTH: usize = 16;

/// Adds the upper half of `part` onto the lower half until one value is left: a fixed tree the
/// compiler turns into vector shuffles.
#[inline(always)]
fn reduce(mut part: [f32; SIMD_WIDTH]) -> f32 {
    let mut n = SIMD_WIDTH;
    while n > 1 {
        n /= 2;
        for i in 0..n {
            part[i] += part[i + n];
        }
    }
    part[0]
}

/// Sum of a 64-wide row, as `SIMD_WIDTH` interleaved partial sums.
#[inline(always)]
pub fn sum_row(x: &[f32; W]) -> f32 {
    let mut part = [0.0f32; SIMD_WIDTH];
    for c in 0..W / SIMD_WIDTH {
        for i in 0..SIMD_WIDTH {
            part[i] += x[c * SIMD_WIDTH + i];
        }
    }
    reduce(part)
}

/// `a . b` of two 64-wide rows, as `SIMD_WIDTH` interleaved partial sums.
#[inline(always)]
pub fn dot_row<const FMA: bool>(a: &[f32], b: &[f32]) -> f32 {
    let (Ok(a), Ok(b)) = (
        <&[f32; W]>::try_from(&a[..W]),
        <&[f32; W]>::try_from(&b[..W]),
    ) else {
        return 0.0;
    };
    let mut part = [0.0f32; SIMD_WIDTH];
    for c in 0..W / SIMD_WIDTH {
        for i in 0..SIMD_WIDTH {
            part[i] = madd::<FMA>(a[c * SIMD_WIDTH + i], b[c * SIMD_WIDTH + i], part[i]);
        }
    }
    reduce(part)
}

/// Multi-head value products with the weights input-major (`value_t` `[64][64]`): for every head
/// `h` and output `o` of its `dh` = 64 / `heads`, `m[h dh + o] = b + inv_h sum_c x[h][c]
/// value_t[c][h dh + o]` with `inv_h = 1 / totals[h]` (`totals` given), else `m[h dh + o] = b +
/// sum_c ...` accumulated onto the bias; the inputs `c` in order either way. `x` is `[heads][64]`.
/// With a common head width all 64 sums stay in registers across the inputs.
#[inline(always)]
pub fn head_values<const FMA: bool>(
    value_t: &[f32],
    bias: &[f32],
    x: &[f32],
    totals: Option<&[f32]>,
    heads: usize,
    m: &mut [f32],
) {
    match W / heads.max(1) {
        4 if heads == 16 => head_values_of::<FMA, 4>(value_t, bias, x, totals, m),
        8 if heads == 8 => head_values_of::<FMA, 8>(value_t, bias, x, totals, m),
        16 if heads == 4 => head_values_of::<FMA, 16>(value_t, bias, x, totals, m),
        _ => head_values_any::<FMA>(value_t, bias, x, totals, heads, m),
    }
}

/// `head_values` for heads of `DH` outputs.
#[inline(always)]
fn head_values_of<const FMA: bool, const DH: usize>(
    value_t: &[f32],
    bias: &[f32],
    x: &[f32],
    totals: Option<&[f32]>,
    m: &mut [f32],
) {
    let (Some(bias), Some(m)) = (bias.get(..W), m.get_mut(..W)) else {
        return;
    };
    let heads = W / DH;
    let mut acc = [0.0f32; W];
    if totals.is_none() {
        acc.copy_from_slice(bias);
    }
    for c in 0..W {
        let Some(vt) = value_t.get(c * W..(c + 1) * W) else {
            return;
        };
        for h in 0..heads {
            let xc = x[h * W + c];
            for o in h * DH..(h + 1) * DH {
                acc[o] = madd::<FMA>(xc, vt[o], acc[o]);
            }
        }
    }
    match totals {
        Some(totals) => {
            for (h, &total) in totals.iter().enumerate().take(heads) {
                let inv = 1.0 / total;
                for o in h * DH..(h + 1) * DH {
                    m[o] = bias[o] + inv * acc[o];
                }
            }
        }
        None => m.copy_from_slice(&acc),
    }
}

/// `head_values` for any head count, one head at a time.
#[inline(always)]
fn head_values_any<const FMA: bool>(
    value_t: &[f32],
    bias: &[f32],
    x: &[f32],
    totals: Option<&[f32]>,
    heads: usize,
    m: &mut [f32],
) {
    let dh = W / heads.max(1);
    for h in 0..heads {
        let md = &mut m[h * dh..(h + 1) * dh];
        let bh = &bias[h * dh..(h + 1) * dh];
        match totals {
            Some(_) => md.fill(0.0),
            None => md.copy_from_slice(bh),
        }
        for (c, &xc) in x[h * W..(h + 1) * W].iter().enumerate() {
            let vc = &value_t[c * W + h * dh..c * W + (h + 1) * dh];
            for (o, &v) in md.iter_mut().zip(vc) {
                *o = madd::<FMA>(xc, v, *o);
            }
        }
        if let Some(totals) = totals {
            let inv = 1.0 / totals[h];
            for (o, &b) in md.iter_mut().zip(bh) {
                *o = b + inv * *o;
            }
        }
    }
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
    fn matmul_rows_equal_matvec_rows() {
        let (inputs, outputs) = (5, 70);
        let wt: Vec<f32> = (0..inputs * outputs)
            .map(|i| ((i * 31 % 17) as f32 - 8.0) / 9.0)
            .collect();
        let bias: Vec<f32> = (0..outputs).map(|o| o as f32 / 10.0).collect();
        for rows in 1..=7 {
            let x: Vec<f32> = (0..rows * inputs)
                .map(|i| ((i * 7 % 5) as f32 - 2.0) / 3.0)
                .collect();
            let mut y = vec![0.0; rows * outputs];
            matmul::<false, 4>(&wt, &bias, &x, &mut y);
            let mut wide = vec![0.0; rows * outputs];
            matmul::<false, 16>(&wt, &bias, &x, &mut wide);
            assert_eq!(y, wide, "rows {rows}");
            for r in 0..rows {
                let mut want = vec![0.0; outputs];
                matvec::<false>(&wt, &bias, &x[r * inputs..(r + 1) * inputs], &mut want);
                for (a, b) in y[r * outputs..(r + 1) * outputs].iter().zip(&want) {
                    assert!((a - b).abs() < 1e-5, "rows {rows}");
                }
            }
        }
    }

    #[test]
    fn matvec_is_bias_plus_product() {
        let wt: Vec<f32> = (0..3 * 2).map(|i| i as f32).collect(); // [3][2]
        let mut y = [0.0; 2];
        matvec::<false>(&wt, &[1.0, -1.0], &[1.0, 2.0, 3.0], &mut y);
        assert_eq!(y, [1.0 + 0.0 + 4.0 + 12.0, -1.0 + 1.0 + 6.0 + 15.0]);
    }
}
