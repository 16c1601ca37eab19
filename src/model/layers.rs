//! Parameter containers for the layer types the model is built from. They hold weights only;
//! the arithmetic lives in the compute paths (`cpu::ops` and the WGSL kernels).

/// LayerNorm epsilon (PyTorch's default, used by every LayerNorm of the model).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// `y = W x + b` with `W` stored row-major as `[outputs, inputs]` (PyTorch's layout).
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    /// Input width (columns of `weight`).
    pub inputs: usize,
    /// Output width (rows of `weight`).
    pub outputs: usize,
    /// `<name>.weight` `[outputs, inputs]`, row-major.
    pub weight: Vec<f32>,
    /// `<name>.bias` `[outputs]`.
    pub bias: Vec<f32>,
}

impl Linear {
    /// An `inputs -> outputs` layer with every parameter zero.
    pub fn zeros(inputs: usize, outputs: usize) -> Self {
        Self {
            inputs,
            outputs,
            weight: vec![0.0; inputs * outputs],
            bias: vec![0.0; outputs],
        }
    }

    /// Row `o` of the weight matrix.
    pub fn row(&self, o: usize) -> &[f32] {
        &self.weight[o * self.inputs..(o + 1) * self.inputs]
    }
}

/// LayerNorm over the last dimension with an affine `weight` (gamma) and `bias` (beta).
#[derive(Debug, Clone, PartialEq)]
pub struct LayerNorm {
    /// `<name>.weight`, gamma `[width]`.
    pub weight: Vec<f32>,
    /// `<name>.bias`, beta `[width]`.
    pub bias: Vec<f32>,
}

impl LayerNorm {
    /// A LayerNorm of `width` channels with every parameter zero.
    pub fn zeros(width: usize) -> Self {
        Self {
            weight: vec![0.0; width],
            bias: vec![0.0; width],
        }
    }
}

/// `Linear -> LayerNorm -> ReLU -> Linear`, the block the official code uses for every small MLP
/// (its indices 0, 1, 3 in an `nn.Sequential`).
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    /// `<name>.0`, the `inputs -> hidden` Linear.
    pub first: Linear,
    /// `<name>.1`, the LayerNorm over `hidden`.
    pub norm: LayerNorm,
    /// `<name>.3`, the `hidden -> outputs` Linear.
    pub second: Linear,
}

impl Mlp {
    /// An `inputs -> hidden -> outputs` MLP with every parameter zero.
    pub fn zeros(inputs: usize, hidden: usize, outputs: usize) -> Self {
        Self {
            first: Linear::zeros(inputs, hidden),
            norm: LayerNorm::zeros(hidden),
            second: Linear::zeros(hidden, outputs),
        }
    }
}

/// A GRU cell with PyTorch's gate order (reset, update, new) in the rows of both matrices.
#[derive(Debug, Clone, PartialEq)]
pub struct GruCell {
    /// `[3H, inputs]` and `[3H]`.
    pub input: Linear,
    /// `[3H, H]` and `[3H]`.
    pub hidden: Linear,
}

impl GruCell {
    /// A GRU cell of `inputs` inputs and state width `width` (H), every parameter zero.
    pub fn zeros(inputs: usize, width: usize) -> Self {
        Self {
            input: Linear::zeros(inputs, 3 * width),
            hidden: Linear::zeros(width, 3 * width),
        }
    }
}
