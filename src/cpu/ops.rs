//! The arithmetic of the model's layers, written as plainly as the maths. Activations are f64 and
//! weights are widened from f32 as they are read, so the reference carries far less rounding than
//! any f32 path it is compared against.

use crate::model::{GruCell, LAYER_NORM_EPS, LayerNorm, Linear, Mlp};

/// `w . x` for an f32 weight row and an f64 activation vector.
pub fn dot(w: &[f32], x: &[f64]) -> f64 {
    w.iter().zip(x).map(|(&a, &b)| f64::from(a) * b).sum()
}

/// `y = W x + b`.
pub fn linear(layer: &Linear, x: &[f64]) -> Vec<f64> {
    debug_assert_eq!(x.len(), layer.inputs);
    (0..layer.outputs)
        .map(|o| f64::from(layer.bias[o]) + dot(layer.row(o), x))
        .collect()
}

/// LayerNorm with biased variance, in place.
pub fn layer_norm(norm: &LayerNorm, x: &mut [f64]) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    let inv = 1.0 / (var + f64::from(LAYER_NORM_EPS)).sqrt();
    for (i, v) in x.iter_mut().enumerate() {
        *v = (*v - mean) * inv * f64::from(norm.weight[i]) + f64::from(norm.bias[i]);
    }
}

pub fn relu(x: &mut [f64]) {
    for v in x {
        *v = v.max(0.0);
    }
}

pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// ELU with alpha = 1.
pub fn elu(x: f64) -> f64 {
    if x > 0.0 { x } else { x.exp_m1() }
}

/// `Linear -> LayerNorm -> ReLU -> Linear`.
pub fn mlp(m: &Mlp, x: &[f64]) -> Vec<f64> {
    let mut hidden = linear(&m.first, x);
    layer_norm(&m.norm, &mut hidden);
    relu(&mut hidden);
    linear(&m.second, &hidden)
}

/// One step of a PyTorch GRU cell: gates r, z, n in that order.
///   r = σ(W_ir x + b_ir + W_hr h + b_hr),  z = σ(W_iz x + b_iz + W_hz h + b_hz),
///   n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn)),  h' = (1 - z) ⊙ n + z ⊙ h.
pub fn gru_cell(cell: &GruCell, x: &[f64], h: &[f64]) -> Vec<f64> {
    let width = h.len();
    let gi = linear(&cell.input, x);
    let gh = linear(&cell.hidden, h);
    (0..width)
        .map(|j| {
            let r = sigmoid(gi[j] + gh[j]);
            let z = sigmoid(gi[width + j] + gh[width + j]);
            let n = (gi[2 * width + j] + r * gh[2 * width + j]).tanh();
            (1.0 - z) * n + z * h[j]
        })
        .collect()
}

/// Element-wise `a + b`.
pub fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}

/// Widens an f32 slice.
pub fn widen(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| f64::from(v)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn layer_norm_normalises_then_scales() {
        let norm = LayerNorm {
            weight: vec![2.0; 4],
            bias: vec![1.0; 4],
        };
        let mut x = vec![1.0, 2.0, 3.0, 4.0];
        layer_norm(&norm, &mut x);
        // mean 2.5, biased variance 1.25
        let inv = 1.0 / (1.25f64 + 1e-5).sqrt();
        let expect = [-1.5, -0.5, 0.5, 1.5].map(|d| d * inv * 2.0 + 1.0);
        for (a, b) in x.iter().zip(expect) {
            assert!(close(*a, b), "{a} vs {b}");
        }
    }

    #[test]
    fn layer_norm_of_a_constant_is_the_bias() {
        let norm = LayerNorm {
            weight: vec![3.0; 3],
            bias: vec![0.25, -1.0, 0.5],
        };
        let mut x = vec![7.0; 3];
        layer_norm(&norm, &mut x);
        assert_eq!(x, vec![0.25, -1.0, 0.5]);
    }

    #[test]
    fn gru_cell_matches_hand_computed_values() {
        // width 1, input 1: rows are (r, z, n).
        let cell = GruCell {
            input: Linear {
                inputs: 1,
                outputs: 3,
                weight: vec![0.5, -1.0, 2.0],
                bias: vec![0.1, 0.2, -0.3],
            },
            hidden: Linear {
                inputs: 1,
                outputs: 3,
                weight: vec![1.5, 0.25, -0.5],
                bias: vec![0.0, 0.1, 0.4],
            },
        };
        let (x, h) = (0.8f64, -0.6f64);
        let r = 1.0 / (1.0 + (-(0.5 * x + 0.1 + 1.5 * h)).exp());
        let z = 1.0 / (1.0 + (-(-1.0 * x + 0.2 + 0.25 * h + 0.1)).exp());
        let n = (2.0 * x - 0.3 + r * (-0.5 * h + 0.4)).tanh();
        let expect = (1.0 - z) * n + z * h;
        let got = gru_cell(&cell, &[x], &[h]);
        // The weights are f32, the formula above uses their f64 spellings: 1e-7 covers the gap.
        assert!((got[0] - expect).abs() < 1e-7, "{} vs {expect}", got[0]);
        // Worked by hand: r = σ(-0.4) = 0.401312, z = σ(-0.65) = 0.342990,
        // n = tanh(1.3 + 0.401312 * 0.7) = tanh(1.580919) = 0.918745,
        // h' = 0.657010 * 0.918745 + 0.342990 * -0.6 = 0.397832.
        assert!((got[0] - 0.397832).abs() < 1e-6, "{}", got[0]);
    }

    #[test]
    fn gru_cell_from_zero_state_with_zero_weights_is_half_tanh_bias() {
        let mut cell = GruCell::zeros(2, 2);
        cell.input.bias = vec![0.0, 0.0, 0.0, 0.0, 1.0, -1.0];
        let got = gru_cell(&cell, &[3.0, 4.0], &[0.0, 0.0]);
        // z = 0.5, n = tanh(±1), h = 0 -> h' = 0.5 tanh(±1)
        assert!(close(got[0], 0.5 * 1f64.tanh()) && close(got[1], -0.5 * 1f64.tanh()));
    }

    #[test]
    fn elu_and_sigmoid() {
        assert_eq!(elu(2.0), 2.0);
        assert!(close(elu(-1.0), (-1f64).exp() - 1.0));
        assert!(close(sigmoid(0.0), 0.5));
    }
}
