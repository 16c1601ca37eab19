//! Kernels over tiles of neighbours stored feature-major: a tile is `[features][TILE]`, one
//! neighbour per slot, so every per-neighbour operation (LayerNorm statistics, products, scores,
//! exponentials) is a vertical vector operation with no horizontal sums. Written against the
//! `Simd` vector type; all `#[inline(always)]`, compiled per instruction set by `isa.rs`.

use super::kernels::W;
use super::simd::{SIMD_WIDTH, Simd};
use crate::model::LAYER_NORM_EPS;

/// Neighbours per tile: one vector of lanes.
pub const TILE: usize = SIMD_WIDTH;

/// A tile column: one feature of every neighbour in the tile.
pub type Column = [f32; TILE];

/// The columns of a feature-major tile.
#[inline(always)]
pub fn columns(x: &[f32]) -> &[Column] {
    x.as_chunks::<TILE>().0
}

/// The columns of a feature-major tile, mutable.
#[inline(always)]
pub fn columns_mut(x: &mut [f32]) -> &mut [Column] {
    x.as_chunks_mut::<TILE>().0
}

/// Output columns per group of a `Blocked` weight matrix.
pub const GROUP: usize = 16;

/// An input-major `[k][64]` weight matrix re-laid as `[64 / GROUP][k][GROUP]`, so the weights a
/// tile product reads for one group of outputs are one contiguous stream.
#[derive(Debug, Clone)]
pub struct Blocked {
    pub inputs: usize,
    pub data: Vec<f32>,
}

impl Blocked {
    pub fn new(wt: &[f32], inputs: usize) -> Self {
        let mut data = vec![0.0; inputs * W];
        for k in 0..inputs {
            for o in 0..W {
                data[(o / GROUP) * inputs * GROUP + k * GROUP + o % GROUP] = wt[k * W + o];
            }
        }
        Self { inputs, data }
    }
}

/// `out[o] += sum_k w[k][o] x[k]` for the 64 output columns of tiles `first..first + P` of
/// back-to-back tiles (`x` `[tiles][k][TILE]`, `out` `[tiles][64][TILE]`); `OB` output columns
/// (dividing `GROUP`) are accumulated at once in registers for each of the `P` tiles. Each
/// broadcast weight serves `P` tiles, so one input step reads `P + OB` values for `P * OB`
/// multiply-adds.
#[inline(always)]
pub fn product_tiles<S: Simd, const OB: usize, const P: usize>(
    w: &Blocked,
    x: &[f32],
    out: &mut [f32],
    first: usize,
) {
    let k = w.inputs;
    let xs = columns(x);
    let outs = columns_mut(out);
    let Some(xs) = xs.get(first * k..(first + P) * k) else {
        return;
    };
    let Some(outs) = outs.get_mut(first * W..(first + P) * W) else {
        return;
    };
    for block in (0..W).step_by(OB) {
        let group = &w.data[(block / GROUP) * k * GROUP..(block / GROUP + 1) * k * GROUP];
        let offset = block % GROUP;
        let mut acc = [[S::splat(0.0); OB]; P];
        for (p, a) in acc.iter_mut().enumerate() {
            for (o, v) in a.iter_mut().enumerate() {
                *v = S::load(&outs[p * W + block + o]);
            }
        }
        for (kk, wk) in group.chunks_exact(GROUP).enumerate() {
            // A loop, not `array::from_fn`: its closure need not inherit the entry point's
            // instruction set (the loads can become calls).
            let mut xv = [S::splat(0.0); P];
            for (p, v) in xv.iter_mut().enumerate() {
                *v = S::load(&xs[p * k + kk]);
            }
            for o in 0..OB {
                let wo = S::splat(wk[offset + o]);
                for p in 0..P {
                    acc[p][o] = S::mul_add(wo, xv[p], acc[p][o]);
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            for (o, v) in a.iter().enumerate() {
                S::store(*v, &mut outs[p * W + block + o]);
            }
        }
    }
}

/// `product_tiles` over every one of `tiles` back-to-back tiles. With `OB` = 16 (a 32-register
/// instruction set) three tiles go at once, eight output columns each (24 accumulators), and the
/// remainder two or one at a time; otherwise one tile at a time. (Three tiles of two columns
/// each on 16 registers, 12 chains of multiply-adds instead of 8, measured no faster on AVX2.)
#[inline(always)]
pub fn product_all<S: Simd, const OB: usize>(
    w: &Blocked,
    x: &[f32],
    out: &mut [f32],
    tiles: usize,
) {
    let mut t = 0;
    if OB >= 16 {
        while t + 3 <= tiles {
            product_tiles::<S, 8, 3>(w, x, out, t);
            t += 3;
        }
        if t + 2 <= tiles {
            product_tiles::<S, 8, 2>(w, x, out, t);
            t += 2;
        }
    }
    while t < tiles {
        product_tiles::<S, OB, 1>(w, x, out, t);
        t += 1;
    }
}

/// LayerNorm statistics over the 64 features of every neighbour slot: the mean and `1 / sqrt(var + eps)`,
/// biased variance.
#[inline(always)]
pub fn layer_norm_stats<S: Simd>(x: &[f32]) -> (S::V, S::V) {
    let cols = columns(x);
    let mut sum = S::splat(0.0);
    for c in cols.iter().take(W) {
        sum = S::add(sum, S::load(c));
    }
    let mean = S::mul(sum, S::splat(1.0 / W as f32));
    let mut var = S::splat(0.0);
    for c in cols.iter().take(W) {
        let d = S::sub(S::load(c), mean);
        var = S::mul_add(d, d, var);
    }
    let var = S::mul(var, S::splat(1.0 / W as f32));
    let inv = S::div(
        S::splat(1.0),
        S::sqrt(S::add(var, S::splat(LAYER_NORM_EPS))),
    );
    (mean, inv)
}

/// One normed value: `(x - mean) inv gamma + beta`.
#[inline(always)]
pub fn normed<S: Simd>(x: S::V, (mean, inv): (S::V, S::V), gamma: f32, beta: f32) -> S::V {
    S::mul_add(
        S::mul(S::sub(x, mean), inv),
        S::splat(gamma),
        S::splat(beta),
    )
}

/// LayerNorm over the 64 features of every neighbour slot, in place, then ReLU when `RELU`.
#[inline(always)]
pub fn layer_norm<S: Simd, const RELU: bool>(x: &mut [f32], gamma: &[f32], beta: &[f32]) {
    let stats = layer_norm_stats::<S>(x);
    for ((col, &g), &b) in columns_mut(x).iter_mut().take(W).zip(gamma).zip(beta) {
        let y = normed::<S>(S::load(col), stats, g, b);
        S::store(if RELU { S::max(y, S::splat(0.0)) } else { y }, col);
    }
}

/// `exp(x)` of every neighbour slot: range reduction `x = n ln2 + r`, `|r| <= ln2 / 2`, a degree-7
/// polynomial for `e^r` and the exponent set directly - within 2 ulp over [-87, 88]. Softmax
/// arguments are <= 0; below -87 the result is clamped to ~1.6e-38 instead of a subnormal.
#[inline(always)]
pub fn exp<S: Simd>(x: S::V) -> S::V {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let a = S::min(S::max(x, S::splat(-87.0)), S::splat(88.0));
    let n = S::round(S::mul(a, S::splat(std::f32::consts::LOG2_E)));
    let r = S::sub(
        S::sub(a, S::mul(n, S::splat(LN2_HI))),
        S::mul(n, S::splat(LN2_LO)),
    );
    let mut p = S::splat(1.987_569_1e-4);
    for c in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        5.000_000_1e-1,
    ] {
        p = S::mul_add(p, r, S::splat(c));
    }
    let e = S::add(S::add(S::mul(p, S::mul(r, r)), r), S::splat(1.0));
    S::mul(e, S::pow2(n))
}

/// `ELU(x) + 1 + min_scale` of one vector, as `max(x, 0) + exp(min(x, 0)) + min_scale` (the
/// `+ 1` cancels the ELU's `- 1`).
#[inline(always)]
fn elu_scale<S: Simd>(v: S::V, min_scale: f32) -> S::V {
    let zero = S::splat(0.0);
    S::add(
        S::add(S::max(v, zero), exp::<S>(S::min(v, zero))),
        S::splat(min_scale),
    )
}

/// `ELU(x) + 1 + min_scale` of every element, in place, `TILE` elements at a time. (A function,
/// not a closure: a closure would not inherit the entry point's instruction set.)
#[inline(always)]
pub fn elu_scales<S: Simd>(x: &mut [f32], min_scale: f32) {
    let (chunks, rest) = x.as_chunks_mut::<TILE>();
    for chunk in chunks {
        S::store(elu_scale::<S>(S::load(chunk), min_scale), chunk);
    }
    if !rest.is_empty() {
        let mut last = [0.0f32; TILE];
        last[..rest.len()].copy_from_slice(rest);
        S::store(elu_scale::<S>(S::load(&last), min_scale), &mut last);
        rest.copy_from_slice(&last[..rest.len()]);
    }
}

#[cfg(test)]
mod tests {
    use super::super::simd::Scalar;
    use super::*;

    #[test]
    fn exp_is_within_two_ulp() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let args: Column = std::array::from_fn(|i| x + i as f32 * 0.000_37);
            let got = exp::<Scalar>(args);
            for (a, g) in args.iter().zip(got) {
                let want = f64::from(*a).exp();
                worst = worst.max((f64::from(g) - want).abs() / (f64::from(f32::EPSILON) * want));
            }
            x += 0.0371;
        }
        assert!(worst <= 2.0, "worst error {worst} ulp");
    }

    #[test]
    fn elu_scales_agree_with_the_formula() {
        let mut x: Vec<f32> = (0..37).map(|i| (i as f32 - 20.0) * 0.37).collect();
        let want: Vec<f64> = x
            .iter()
            .map(|&v| {
                let v = f64::from(v);
                (if v > 0.0 { v } else { v.exp_m1() }) + 1.0 + 1e-3
            })
            .collect();
        elu_scales::<Scalar>(&mut x, 1e-3);
        for (g, w) in x.iter().zip(want) {
            assert!((f64::from(*g) - w).abs() <= 2e-7 * w.max(1.0), "{g} vs {w}");
        }
    }

    #[test]
    fn product_and_layer_norm_agree_with_row_formulas() {
        let k = 5;
        let wt: Vec<f32> = (0..k * W)
            .map(|i| ((i * 29 % 13) as f32 - 6.0) / 7.0)
            .collect();
        let x: Vec<f32> = (0..k * TILE)
            .map(|i| ((i * 17 % 11) as f32 - 5.0) / 3.0)
            .collect();
        let mut out = vec![0.5f32; W * TILE];
        product_tiles::<Scalar, 4, 1>(&Blocked::new(&wt, k), &x, &mut out, 0);
        for o in 0..W {
            for r in 0..TILE {
                let want: f32 = 0.5
                    + (0..k)
                        .map(|kk| wt[kk * W + o] * x[kk * TILE + r])
                        .sum::<f32>();
                assert!((out[o * TILE + r] - want).abs() < 1e-4);
            }
        }
        let gamma: Vec<f32> = (0..W).map(|c| 1.0 + c as f32 / 64.0).collect();
        let beta: Vec<f32> = (0..W).map(|c| c as f32 / 128.0).collect();
        let mut normed = out.clone();
        layer_norm::<Scalar, false>(&mut normed, &gamma, &beta);
        for r in 0..TILE {
            let col: Vec<f64> = (0..W).map(|c| f64::from(out[c * TILE + r])).collect();
            let mean = col.iter().sum::<f64>() / 64.0;
            let var = col.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / 64.0;
            for c in 0..W {
                let want = (col[c] - mean) / (var + 1e-5).sqrt() * f64::from(gamma[c])
                    + f64::from(beta[c]);
                assert!((f64::from(normed[c * TILE + r]) - want).abs() < 1e-4);
            }
        }
    }
}
