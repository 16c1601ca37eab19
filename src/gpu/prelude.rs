//! The constants Rust and WGSL share, written once: `prelude` declares each as a WGSL `const`
//! from the Rust value, and every kernel's source starts with it (`KernelSpec::new`), so no
//! shader spells one of them out. The layer-norm epsilon and the Laplace scale floor are the
//! model's (`model::LAYER_NORM_EPS`, `cpu::refine::MIN_SCALE`), the head count bound and the
//! hidden width the kernels', the neighbour region's offsets the weight packer's
//! (`weights::NEIGHBOUR_REGION`), the retrieval's box hierarchy's (`geometry::BOX_CHUNK`,
//! `BOX_SLACK`, `BOX_MARGIN`). It also declares the active list's record (`upload::ActiveRow`),
//! which every kernel reading the list shares.

use super::neighbour_code::literal;
use super::weights::{NEIGHBOUR_REGION, NEIGHBOUR_VEC4};
use crate::cpu::refine::MIN_SCALE;
use crate::geometry::{BOX_CHUNK, BOX_MARGIN, BOX_SLACK};
use crate::model::{HIDDEN, LAYER_NORM_EPS};

/// Heads the attention kernels' workgroup arrays have room for.
pub const MAX_HEADS: usize = 8;

/// One entry of an iteration's active list: the row it runs, that row's iteration (0-based) and
/// its radius factor `decay * 0.5^i` as the host computes it (`ModelConfig::radius_factor`).
const ACTIVE_ROW: &str = "struct ActiveRow {\n    row: u32,\n    iteration: u32,\n    \
                          radius_factor: f32,\n    pad: u32,\n}\n";

/// The WGSL `const` declarations of every shared constant.
pub fn prelude() -> String {
    let f32 = |v: f32| literal(v, "a shared constant").unwrap_or_else(|_| format!("{v:e}f"));
    let mut s = String::from("// Shared with Rust, generated from it (src/gpu/prelude.rs).\n");
    let mut u32 = |name: &str, v: usize| s.push_str(&format!("const {name}: u32 = {v}u;\n"));
    u32("HIDDEN", HIDDEN);
    u32("MAX_HEADS", MAX_HEADS);
    // The neighbour region (vec4 offsets), as `weights::neighbour_region` lays it out.
    u32("NEIGHBOUR_VEC4", NEIGHBOUR_VEC4);
    let mut at = 0;
    for &(name, vec4s) in &NEIGHBOUR_REGION {
        u32(name, at);
        at += vec4s;
    }
    u32("BOX_CHUNK", BOX_CHUNK);
    s.push_str(&format!("const LN_EPS: f32 = {};\n", f32(LAYER_NORM_EPS)));
    s.push_str(&format!("const BOX_SLACK: f32 = {};\n", f32(BOX_SLACK)));
    s.push_str(&format!("const BOX_MARGIN: f32 = {};\n", f32(BOX_MARGIN)));
    s.push_str(&format!(
        "const MIN_SCALE: f32 = {};\n",
        f32(MIN_SCALE as f32)
    ));
    s.push_str(ACTIVE_ROW);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_prelude_declares_the_rust_values() {
        let p = prelude();
        assert!(p.contains("const HIDDEN: u32 = 64u;"), "{p}");
        assert!(p.contains("const MAX_HEADS: u32 = 8u;"), "{p}");
        assert!(p.contains("const NEIGHBOUR_VEC4: u32 = 3424u;"), "{p}");
        assert!(p.contains("const SECOND1: u32 = 1184u;"), "{p}");
        assert!(p.contains("const OUT_B: u32 = 3408u;"), "{p}");
        assert!(p.contains("const BOX_CHUNK: u32 = 32u;"), "{p}");
        assert!(p.contains(&format!(
            "BOX_MARGIN: f32 = {};",
            literal(1e-3, "").unwrap()
        )));
        // 1e-5 and 1e-3 as exact f32 hexadecimal literals.
        assert!(p.contains(&format!("LN_EPS: f32 = {};", literal(1e-5, "").unwrap())));
        assert!(p.contains(&format!("MIN_SCALE: f32 = {};", literal(1e-3, "").unwrap())));
    }
}
