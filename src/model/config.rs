//! The model's sizes and hyper-parameters, and the index and radius rules that follow from them
//! (docs/model.md, "Sizes and names" and "Iteration").

/// Hidden width of every layer of the refinement model (fixed by the official code).
pub const HIDDEN: usize = 64;

/// Sizes inferred from the weight shapes plus the hyper-parameters read from the file's metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelConfig {
    /// D: width of the backbone's per-mode embedding.
    pub embed_dim: usize,
    /// N: anchors (segments) per trajectory, one encoder block each.
    pub segments: usize,
    /// T: future steps per trajectory.
    pub future_steps: usize,
    /// I: refinement iterations the model was trained with.
    pub iterations: usize,
    /// Attention heads (HIDDEN / heads per head).
    pub num_heads: usize,
    /// Smallest retrieval radius, metres.
    pub r_lo: f32,
    /// Largest retrieval radius, metres.
    pub r_hi: f32,
    /// Radius at iteration 0 as a fraction of the path length; halves every iteration.
    pub radius_decay: f32,
    /// K the weights were trained for, when the file says (`num_modes` metadata); the shapes
    /// do not fix it.
    pub num_modes: Option<usize>,
}

impl ModelConfig {
    /// Steps decoded per segment (T / N).
    pub fn steps_per_segment(&self) -> usize {
        self.future_steps / self.segments
    }

    /// Step index of segment `s`'s anchor: `(s + 1) T / N - 1`.
    pub fn segment_end(&self, segment: usize) -> usize {
        (segment + 1) * self.steps_per_segment() - 1
    }

    /// Width of one attention head.
    pub fn head_dim(&self) -> usize {
        HIDDEN / self.num_heads
    }

    /// Fraction of the path length used as radius at `iteration` (0-based): `decay * 0.5^i`,
    /// formed in double precision and rounded once, as the official code's constants are.
    pub fn radius_factor(&self, iteration: usize) -> f32 {
        let halvings = i32::try_from(iteration).unwrap_or(i32::MAX);
        (f64::from(self.radius_decay) * 0.5f64.powi(halvings)) as f32
    }

    /// Retrieval radius for a mode whose path length is `path_length` metres.
    pub fn radius(&self, iteration: usize, path_length: f32) -> f32 {
        let r = path_length * self.radius_factor(iteration);
        if r < self.r_lo {
            self.r_lo
        } else if r > self.r_hi {
            self.r_hi
        } else {
            r
        }
    }
}

#[cfg(test)]
impl ModelConfig {
    /// The Argoverse 1 configuration (D = 128, 8 heads, 5 iterations, radii 2-10 m) with
    /// `future_steps` and `segments` chosen by a unit test.
    pub(crate) fn for_tests(future_steps: usize, segments: usize) -> Self {
        Self {
            embed_dim: 128,
            segments,
            future_steps,
            iterations: 5,
            num_heads: 8,
            r_lo: 2.0,
            r_hi: 10.0,
            radius_decay: 0.8,
            num_modes: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(future_steps: usize, segments: usize) -> ModelConfig {
        ModelConfig::for_tests(future_steps, segments)
    }

    #[test]
    fn segment_ends_match_the_official_indices_for_t30() {
        // The official code hard-codes negative indices into 30 steps for these N.
        let official: [(usize, &[i32]); 5] = [
            (1, &[-1]),
            (2, &[-16, -1]),
            (3, &[-21, -11, -1]),
            (5, &[-25, -19, -13, -7, -1]),
            (6, &[-26, -21, -16, -11, -6, -1]),
        ];
        for (n, idx) in official {
            let c = config(30, n);
            let ends: Vec<i32> = (0..n).map(|s| c.segment_end(s) as i32 - 30).collect();
            assert_eq!(ends, idx, "N = {n}");
        }
    }

    #[test]
    fn segment_ends_for_t60() {
        let expect: [(usize, &[usize]); 6] = [
            (1, &[59]),
            (2, &[29, 59]),
            (3, &[19, 39, 59]),
            (4, &[14, 29, 44, 59]),
            (5, &[11, 23, 35, 47, 59]),
            (6, &[9, 19, 29, 39, 49, 59]),
        ];
        for (n, ends) in expect {
            let c = config(60, n);
            assert_eq!(
                (0..n).map(|s| c.segment_end(s)).collect::<Vec<_>>(),
                ends,
                "N = {n}"
            );
            assert_eq!(c.steps_per_segment() * n, 60);
        }
    }

    #[test]
    fn radius_rule_halves_and_clamps() {
        let c = config(30, 2);
        assert_eq!(c.radius_factor(0), 0.8);
        assert_eq!(c.radius_factor(1), 0.4);
        assert_eq!(c.radius_factor(4), 0.05);
        assert_eq!(c.radius(0, 5.0), 4.0);
        assert_eq!(c.radius(0, 1.0), 2.0, "clamped to r_lo");
        assert_eq!(c.radius(0, 40.0), 10.0, "clamped to r_hi");
        assert_eq!(c.radius(1, 20.0), 8.0);
        assert_eq!(c.radius(3, 20.0), 2.0);
        assert_eq!(c.radius(2, 0.0), 2.0);
    }
}
