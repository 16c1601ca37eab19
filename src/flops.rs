//! Analytic FLOP count of the refinement model - the paper's "Flops" column - from the real
//! neighbour and iteration counts of a run. Only the multiply-adds of the linear layers and of the
//! attention are counted (norms, activations and the retrieval are not), 2 FLOPs each:
//!
//! - per retrieved neighbour: the three input MLPs `3 x (2*64 + 64*64)`, the aggregation layer
//!   `64*64`, key and value `2 x 64*64`, and the attention `64 + 64` (score and weighted value);
//! - per anchor (mode and segment): the query `64*64`, the gated update `4 x 64*64` (`lin_ih`,
//!   `lin_hh`, `lin_self`, `out_proj`), the feed-forward `2 x 64*256`, and the offset and scale
//!   decoders `2 x (64*64 + 64*2T/N)`;
//! - per mode and iteration: the logit decoder `64*64 + 64`, the GRU cell `2 x 64*192`, and the
//!   score head `64*64 + 64`;
//! - per mode once: the compressor `D*64`, the GRU cell and the score head for the initial score.
//!
//! These are the model's FLOPs, what the official implementation executes; the fused CPU path
//! executes about half of the per-neighbour ones thanks to exact rewrites (see `fused::anchor`).

use crate::model::{HIDDEN, ModelConfig};
use crate::scene::RefineOutput;

/// Multiply-adds per unit of work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MultiplyAdds {
    pub per_neighbour: u64,
    pub per_anchor: u64,
    pub per_mode_iteration: u64,
    pub per_mode_start: u64,
}

impl MultiplyAdds {
    pub fn of(config: &ModelConfig) -> Self {
        let h = HIDDEN as u64;
        let square = h * h;
        let gru = 2 * h * 3 * h;
        let score = square + h;
        let segment_out = 2 * config.steps_per_segment() as u64;
        Self {
            per_neighbour: 3 * (2 * h + square) + square + 2 * square + 2 * h,
            per_anchor: square + 4 * square + 2 * h * 4 * h + 2 * (square + h * segment_out),
            per_mode_iteration: (square + h) + gru + score,
            per_mode_start: config.embed_dim as u64 * h + gru + score,
        }
    }
}

/// What a run did, in units of work.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Work {
    pub scenes: u64,
    pub neighbours: u64,
    pub mode_iterations: u64,
    pub anchors: u64,
}

impl Work {
    pub fn of(out: &RefineOutput) -> Self {
        let iterations: u64 = out.iterations.iter().map(|&i| i.max(0) as u64).sum();
        let mode_iterations = iterations * out.modes as u64;
        Self {
            scenes: out.agents() as u64,
            neighbours: out.total_edges(),
            mode_iterations,
            anchors: mode_iterations * out.segments as u64,
        }
    }

    /// Model FLOPs of this work.
    pub fn flops(&self, config: &ModelConfig, modes: usize) -> u64 {
        let m = MultiplyAdds::of(config);
        2 * (self.neighbours * m.per_neighbour
            + self.anchors * m.per_anchor
            + self.mode_iterations * m.per_mode_iteration
            + self.scenes * modes as u64 * m.per_mode_start)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_neighbour_count_is_the_sum_of_its_layers() {
        let config = ModelConfig::for_tests(30, 2);
        let m = MultiplyAdds::of(&config);
        assert_eq!(m.per_neighbour, 3 * 4224 + 4096 + 8192 + 128);
        assert_eq!(m.per_anchor, 4096 + 16384 + 32768 + 2 * (4096 + 64 * 30));
        assert_eq!(m.per_mode_iteration, 4160 + 24576 + 4160);
        assert_eq!(m.per_mode_start, 128 * 64 + 24576 + 4160);
        let work = Work {
            scenes: 1,
            neighbours: 5300,
            mode_iterations: 30,
            anchors: 60,
        };
        let mflops = work.flops(&config, 6) as f64 / 1e6;
        assert!((275.0..285.0).contains(&mflops), "{mflops}");
    }
}
