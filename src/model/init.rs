//! Fresh weights, initialised as the official code initialises the model, from a value-stable
//! generator so that a seed gives the same file on every platform:
//! - every Linear: weight xavier-uniform, U(-a, a) with a = sqrt(6 / (fan_in + fan_out)); bias 0;
//! - LayerNorm: weight 1, bias 0;
//! - the flag embeddings (`is_intersection_embed`, `turn_direction_embed`,
//!   `traffic_control_embed`): N(0, 0.02);
//! - `pos_embed`: 0;
//! - the score GRU: each of the three gate blocks of `weight_ih` xavier-uniform on its own
//!   [H, H] shape, each gate block of `weight_hh` orthogonal, biases 0.
//!
//! Each parameter draws from its own stream (its position in the parameter table), so the value
//! of one parameter does not depend on the sizes of the others. The joint model's interaction
//! blocks (docs/joint.md) come last in the table and follow the same scheme (Linear weights,
//! `out_proj` included, xavier-uniform; LayerNorms 1 and 0).

use super::config::{HIDDEN, ModelConfig};
use super::joint::ModelFamily;
use super::weights::Weights;
use crate::rng::StableRng;
use crate::tensor_file::TensorWriter;

/// `weights` (fresh from `Weights::initialised` with `seed`) as a file marked untrained
/// (metadata `trained` = "false", the preset `config` and the command that makes it).
pub fn untrained_file(weights: &Weights, config: &str, seed: u64) -> TensorWriter {
    let mut writer = weights.to_writer();
    let model = match weights.family() {
        ModelFamily::Official => String::new(),
        family => format!(" --model {family}"),
    };
    writer
        .metadata("trained", "false")
        .metadata("config", config)
        .metadata("seed", seed.to_string())
        .metadata(
            "init",
            format!("smartrefine init-weights --config {config}{model} --seed {seed}"),
        );
    writer
}

impl Weights {
    /// A model of `config` initialised from `seed`.
    pub fn initialised(config: ModelConfig, seed: u64) -> Weights {
        initialised(config, ModelFamily::Official, seed)
    }

    /// A model of `family` and `config` initialised from `seed`; its official parameters are
    /// those of the official model of that seed (the interaction blocks draw from the streams
    /// after them).
    pub fn initialised_of(config: ModelConfig, family: ModelFamily, seed: u64) -> Weights {
        initialised(config, family, seed)
    }
}

fn initialised(config: ModelConfig, family: ModelFamily, seed: u64) -> Weights {
    let mut weights = Weights::zeros_of(config, family);
    let mut stream = 0u64;
    weights.visit(&mut |name, shape, data| {
        stream += 1;
        let mut rng = StableRng::new(seed, stream);
        let is_bias = name.ends_with(".bias") || name.contains(".bias_");
        if name.ends_with("_embed") && name != "pos_embed" {
            data.iter_mut()
                .for_each(|v| *v = rng.gaussian(0.0, 0.02) as f32);
        } else if name == "pos_embed" || is_bias {
            data.fill(0.0);
        } else if name.ends_with("weight_ih_l0") {
            for block in data.chunks_mut(HIDDEN * shape[1]) {
                xavier(&mut rng, block, shape[1], HIDDEN);
            }
        } else if name.ends_with("weight_hh_l0") {
            for block in data.chunks_mut(HIDDEN * HIDDEN) {
                orthogonal(&mut rng, block, HIDDEN);
            }
        } else if shape.len() == 1 {
            // LayerNorm gamma.
            data.fill(1.0);
        } else {
            xavier(&mut rng, data, shape[1], shape[0]);
        }
    });
    weights
}

/// Xavier-uniform for a row-major [fan_out, fan_in] matrix.
fn xavier(rng: &mut StableRng, data: &mut [f32], fan_in: usize, fan_out: usize) {
    let bound = (6.0 / (fan_in + fan_out) as f64).sqrt();
    data.iter_mut()
        .for_each(|v| *v = rng.uniform(-bound, bound) as f32);
}

/// A random orthogonal n x n matrix: the Q of a QR factorisation (modified Gram-Schmidt) of a
/// standard normal matrix, with R's diagonal made positive as PyTorch's `orthogonal_` does.
fn orthogonal(rng: &mut StableRng, data: &mut [f32], n: usize) {
    let mut a: Vec<Vec<f64>> = (0..n)
        .map(|_| (0..n).map(|_| rng.normal()).collect())
        .collect();
    // Columns of `a` are orthonormalised in place; a[r][c] is row r, column c.
    for c in 0..n {
        for prev in 0..c {
            let dot: f64 = (0..n).map(|r| a[r][c] * a[r][prev]).sum();
            for row in a.iter_mut() {
                row[c] -= dot * row[prev];
            }
        }
        let norm = (0..n).map(|r| a[r][c] * a[r][c]).sum::<f64>().sqrt();
        let scale = if norm > 0.0 { 1.0 / norm } else { 0.0 };
        for row in a.iter_mut() {
            row[c] *= scale;
        }
    }
    for (r, row) in a.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            data[r * n + c] = *v as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> ModelConfig {
        ModelConfig::for_tests(30, 2)
    }

    #[test]
    fn follows_the_official_scheme() {
        let w = Weights::initialised(config(), 0);
        assert!(w.pos_embed.iter().all(|&v| v == 0.0));
        assert!(w.fc_encoder.bias.iter().all(|&v| v == 0.0));
        let bound = (6.0f32 / (128.0 + 64.0)).sqrt();
        assert!(w.fc_encoder.weight.iter().all(|v| v.abs() <= bound));
        let spread = w
            .fc_encoder
            .weight
            .iter()
            .map(|v| v.abs())
            .fold(0.0, f32::max);
        assert!(spread > 0.9 * bound, "uses the whole range: {spread}");
        let b = &w.blocks[1];
        assert!(b.norm1.weight.iter().all(|&v| v == 1.0));
        assert!(b.norm1.bias.iter().all(|&v| v == 0.0));
        let e = &b.turn_direction_embed;
        let std = (e.iter().map(|v| v * v).sum::<f32>() / e.len() as f32).sqrt();
        assert!((0.012..0.028).contains(&std), "embedding std {std}");
        // Every gate block of weight_hh is orthogonal: Q^T Q = I.
        let hh = &w.score_gru.hidden.weight;
        for gate in 0..3 {
            let q = &hh[gate * 4096..(gate + 1) * 4096];
            for i in 0..64 {
                for j in 0..64 {
                    let dot: f32 = (0..64).map(|r| q[r * 64 + i] * q[r * 64 + j]).sum();
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-4, "gate {gate} ({i}, {j}): {dot}");
                }
            }
        }
    }

    #[test]
    fn a_joint_model_holds_the_official_model_of_its_seed() {
        let joint = initialised(config(), ModelFamily::Joint, 5);
        assert!(joint.is_joint() && joint.interaction.len() == 2);
        assert_eq!(
            joint.official(),
            initialised(config(), ModelFamily::Official, 5)
        );
        let b = &joint.interaction[1];
        assert!(b.edge_norm.weight.iter().all(|&v| v == 1.0));
        assert!(b.out_proj.weight.iter().any(|&v| v != 0.0));
        assert!(b.out_proj.bias.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn a_seed_gives_one_model() {
        assert_eq!(
            Weights::initialised(config(), 3),
            Weights::initialised(config(), 3)
        );
        assert_ne!(
            Weights::initialised(config(), 3),
            Weights::initialised(config(), 4)
        );
    }
}
