//! Instruction-set dispatch: the fused kernels are generic and `#[inline(always)]`, and these
//! entry points compile them once per instruction set. The best one this processor supports is
//! chosen once, at run time.

use super::anchor::Scratch;
use super::scene::{FusedState, iterate, iterate_joint, start};
use super::simd::Scalar;
#[cfg(target_arch = "x86_64")]
use super::simd::{Avx2, Avx512};
use super::weights::FusedWeights;
use crate::geometry::LaneIndex;
use crate::model::ModelConfig;
use crate::scene::SceneBatch;

/// The instruction sets the fused path is compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// x86-64 with AVX-512 (F, VL) and FMA.
    Avx512,
    /// x86-64 with AVX2 and FMA.
    Avx2,
    /// Whatever the target compiles for by default (fused multiply-add where it is baseline).
    Portable,
}

impl Isa {
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("fma")
            {
                return Self::Avx512;
            }
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "AVX-512",
            Self::Avx2 => "AVX2+FMA",
            Self::Portable => "portable",
        }
    }
}

/// Fused multiply-add is part of the baseline on aarch64.
const PORTABLE_FMA: bool = cfg!(target_arch = "aarch64");

macro_rules! entry_points {
    ($start:ident, $iterate:ident, $joint:ident, $features:literal, $simd:ty, $ob:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        fn $start(
            fw: &FusedWeights,
            c: &ModelConfig,
            b: &SceneBatch,
            s: usize,
            max: usize,
        ) -> (FusedState, Vec<f32>) {
            start::<true>(fw, c, b, s, max)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        fn $iterate(
            fw: &FusedWeights,
            c: &ModelConfig,
            b: &SceneBatch,
            lanes: &LaneIndex,
            s: usize,
            state: &mut FusedState,
            iteration: usize,
            scratch: &mut Scratch,
        ) -> Vec<f32> {
            iterate::<true, $simd, $ob>(fw, c, b, lanes, s, state, iteration, scratch)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        fn $joint(
            fw: &FusedWeights,
            c: &ModelConfig,
            b: &SceneBatch,
            lanes: &LaneIndex,
            scene: usize,
            states: &mut [FusedState],
            iteration: usize,
            scratch: &mut Scratch,
        ) -> Vec<Vec<f32>> {
            iterate_joint::<true, $simd, $ob>(fw, c, b, lanes, scene, states, iteration, scratch)
        }
    };
}

// The last argument is how many output columns a tile product keeps in registers: 16 columns of
// 16 elements fill 16 of AVX-512's 32 registers. AVX2 needs 2 registers per column and has 16:
// 4 columns (8 accumulators, 2 for the tile's inputs, 1 for the weight) - at 8 the accumulators
// alone took all 16 and the compiler spilled them to the stack on every input.
entry_points!(
    start_avx512,
    iterate_avx512,
    joint_avx512,
    "avx512f,avx512vl,avx2,fma",
    Avx512,
    16
);
entry_points!(start_avx2, iterate_avx2, joint_avx2, "avx2,fma", Avx2, 4);

/// Step 0 of scene `s` with the given instruction set.
pub fn start_scene(
    isa: Isa,
    fw: &FusedWeights,
    c: &ModelConfig,
    b: &SceneBatch,
    s: usize,
    max: usize,
) -> (FusedState, Vec<f32>) {
    match isa {
        // SAFETY: `Isa::detect` returned this variant only after checking the features.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { start_avx512(fw, c, b, s, max) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { start_avx2(fw, c, b, s, max) },
        _ => start::<PORTABLE_FMA>(fw, c, b, s, max),
    }
}

/// Iteration `iteration` of agent `s` with the given instruction set; `lanes` indexes the
/// agent's scene.
#[allow(clippy::too_many_arguments)]
pub fn iterate_scene(
    isa: Isa,
    fw: &FusedWeights,
    c: &ModelConfig,
    b: &SceneBatch,
    lanes: &LaneIndex,
    s: usize,
    state: &mut FusedState,
    iteration: usize,
    scratch: &mut Scratch,
) -> Vec<f32> {
    match isa {
        // SAFETY: `Isa::detect` returned this variant only after checking the features.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { iterate_avx512(fw, c, b, lanes, s, state, iteration, scratch) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { iterate_avx2(fw, c, b, lanes, s, state, iteration, scratch) },
        _ => iterate::<PORTABLE_FMA, Scalar, 4>(fw, c, b, lanes, s, state, iteration, scratch),
    }
}

/// Iteration `iteration` of the agents of scene `scene` together (the joint model) with the
/// given instruction set; `states` theirs in agent order, `lanes` indexes the scene.
#[allow(clippy::too_many_arguments)]
pub fn iterate_joint_scene(
    isa: Isa,
    fw: &FusedWeights,
    c: &ModelConfig,
    b: &SceneBatch,
    lanes: &LaneIndex,
    scene: usize,
    states: &mut [FusedState],
    iteration: usize,
    scratch: &mut Scratch,
) -> Vec<Vec<f32>> {
    match isa {
        // SAFETY: `Isa::detect` returned this variant only after checking the features.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { joint_avx512(fw, c, b, lanes, scene, states, iteration, scratch) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { joint_avx2(fw, c, b, lanes, scene, states, iteration, scratch) },
        _ => iterate_joint::<PORTABLE_FMA, Scalar, 4>(
            fw, c, b, lanes, scene, states, iteration, scratch,
        ),
    }
}
