//! The Rust mirrors of the WGSL structs (params records, scene, lane and anchor records) field by
//! field: every member's name and byte offset, read from the WGSL by naga, against the Rust
//! struct's `offset_of!`, sub-structs followed down to their leaves. Padding members (`pad...`
//! in WGSL, `_pad` in Rust) are left out of the comparison; the total sizes must agree too.

use std::mem::offset_of;

use super::anchors::AnchorsParams;
use super::attend::{self, AttendParams};
use super::bindings::{Resource, parse_for_tests};
use super::head::HeadParams;
use super::start::StartParams;
use super::update::UpdateParams;
use super::upload::{ActiveRow, AnchorRecord, LaneRecord, SceneRecord};
use super::weights::{AttentionAt, LaneEmbedAt, LinearAt, MlpAt, NormAt, QualityAt, UpdateAt};
use super::{anchors, head, start, update};

type Leaves = Vec<(String, usize)>;

/// A Rust struct that mirrors a WGSL one: its leaf fields as WGSL names them.
trait Mirror {
    fn leaves(prefix: &str, at: usize, out: &mut Leaves);
}

/// Plain fields, named as in WGSL.
macro_rules! plain {
    ($out:ident, $prefix:ident, $at:ident, $ty:ty: $($field:ident),*) => {
        $($out.push((format!("{}{}", $prefix, stringify!($field)), $at + offset_of!($ty, $field)));)*
    };
}

/// A field holding a mirrored struct that WGSL holds under the same name.
macro_rules! nested {
    ($out:ident, $prefix:ident, $at:ident, $ty:ty: $($field:ident: $inner:ty),*) => {
        $(<$inner>::leaves(
            &format!("{}{}.", $prefix, stringify!($field)),
            $at + offset_of!($ty, $field),
            $out,
        );)*
    };
}

/// A field holding a mirrored struct whose members WGSL lists in the outer struct itself.
macro_rules! inline {
    ($out:ident, $prefix:ident, $at:ident, $ty:ty: $($field:ident: $inner:ty),*) => {
        $(<$inner>::leaves($prefix, $at + offset_of!($ty, $field), $out);)*
    };
}

impl Mirror for LinearAt {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, LinearAt: w, b, inputs, outputs);
    }
}

impl Mirror for NormAt {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, NormAt: g, b);
    }
}

impl Mirror for MlpAt {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        nested!(out, p, at, MlpAt: first: LinearAt, norm: NormAt, second: LinearAt);
    }
}

impl Mirror for QualityAt {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        nested!(out, p, at, QualityAt: gru_input: LinearAt, gru_hidden: LinearAt, score: MlpAt);
    }
}

impl Mirror for LaneEmbedAt {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        nested!(out, p, at, LaneEmbedAt: origin_mlp: MlpAt);
        // `lane_bias: [u32; 2]` is `lane_bias0`, `lane_bias1` in WGSL.
        for i in 0..2 {
            out.push((
                format!("{p}lane_bias{i}"),
                at + offset_of!(LaneEmbedAt, lane_bias) + 4 * i,
            ));
        }
    }
}

impl Mirror for AttentionAt {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        nested!(out, p, at, AttentionAt: norm1: NormAt, lin_q: LinearAt, lin_k: LinearAt,
            lin_v: LinearAt);
    }
}

impl Mirror for UpdateAt {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        nested!(out, p, at, UpdateAt: norm1: NormAt, lin_self: LinearAt, lin_ih: LinearAt,
            lin_hh: LinearAt, out_proj: LinearAt, norm2: NormAt, ff_in: LinearAt,
            ff_out: LinearAt);
    }
}

impl Mirror for StartParams {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, StartParams: scenes, modes, embed_dim, pos_embed, first_row);
        nested!(out, p, at, StartParams: fc_encoder: LinearAt);
        inline!(out, p, at, StartParams: quality: QualityAt);
    }
}

impl Mirror for AnchorsParams {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, AnchorsParams: active_count, modes, steps, segments,
            steps_per_segment, r_lo, r_hi, fence);
    }
}

impl Mirror for AttendParams {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, AttendParams: modes, segments, segment, max_iterations,
            heads, head_dim, key_scale);
        inline!(out, p, at, AttendParams: lane_embed: LaneEmbedAt);
        plain!(out, p, at, AttendParams: fence);
        inline!(out, p, at, AttendParams: attention: AttentionAt);
    }
}

impl Mirror for UpdateParams {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, UpdateParams: modes, steps, segment, steps_per_segment, pos_embed);
        inline!(out, p, at, UpdateParams: block: UpdateAt);
        nested!(out, p, at, UpdateParams: loc: MlpAt, scale: MlpAt);
    }
}

impl Mirror for HeadParams {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, HeadParams: modes, pos_embed, active_count);
        nested!(out, p, at, HeadParams: logit: MlpAt);
        inline!(out, p, at, HeadParams: quality: QualityAt);
    }
}

impl Mirror for SceneRecord {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, SceneRecord: origin, rotation, lanes, boxes);
    }
}

impl Mirror for ActiveRow {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, ActiveRow: row, iteration, radius_factor);
    }
}

impl Mirror for LaneRecord {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, LaneRecord: position, vector, flags);
    }
}

impl Mirror for AnchorRecord {
    fn leaves(p: &str, at: usize, out: &mut Leaves) {
        plain!(out, p, at, AnchorRecord: position, heading, radius, scene, iteration);
    }
}

/// The leaves of WGSL struct `name` in `source` (members of struct type followed down), padding
/// left out, and its size.
fn wgsl_leaves(source: &str, name: &str) -> (Leaves, usize) {
    let module = parse_for_tests(source);
    let (_, ty) = module
        .types
        .iter()
        .find(|(_, ty)| ty.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("no struct `{name}` in the WGSL"));
    fn walk(module: &naga::Module, inner: &naga::TypeInner, p: &str, at: usize, out: &mut Leaves) {
        let naga::TypeInner::Struct { members, .. } = inner else {
            return;
        };
        for m in members {
            let name = m.name.clone().unwrap_or_default();
            let offset = at + m.offset as usize;
            match &module.types[m.ty].inner {
                inner @ naga::TypeInner::Struct { .. } => {
                    walk(module, inner, &format!("{p}{name}."), offset, out)
                }
                _ if name.starts_with("pad") => {}
                _ => out.push((format!("{p}{name}"), offset)),
            }
        }
    }
    let mut out = Leaves::new();
    walk(&module, &ty.inner, "", 0, &mut out);
    (out, ty.inner.size(module.to_ctx()) as usize)
}

fn check<T: Mirror>(source: &str, name: &str) {
    let mut rust = Leaves::new();
    T::leaves("", 0, &mut rust);
    let (wgsl, size) = wgsl_leaves(source, name);
    assert_eq!(
        rust, wgsl,
        "`{name}`: the Rust mirror's fields (left) against the WGSL's"
    );
    assert_eq!(size, size_of::<T>(), "`{name}`: size");
}

#[test]
fn every_mirror_has_the_fields_and_offsets_of_its_wgsl_struct() {
    let attend = attend::tiled_spec(false, attend::Tile::Rows64).source;
    check::<StartParams>(&start::spec().source, "StartParams");
    check::<AnchorsParams>(&anchors::spec().source, "AnchorsParams");
    check::<AttendParams>(&attend, "AttendParams");
    check::<UpdateParams>(&update::spec().source, "UpdateParams");
    check::<HeadParams>(&head::spec().source, "HeadParams");
    check::<SceneRecord>(&attend, "Scene");
    check::<LaneRecord>(&attend, "Lane");
    check::<AnchorRecord>(&attend, "Anchor");
    check::<ActiveRow>(&attend, "ActiveRow");
}

#[test]
fn a_moved_or_renamed_field_is_named() {
    let wgsl = "struct P { a: u32, b: f32, pad0: u32, c: u32 }\n\
                @group(0) @binding(0) var<uniform> p: P;\n\
                @compute @workgroup_size(1) fn main() { let x = p.a; }";
    let (leaves, size) = wgsl_leaves(wgsl, "P");
    let want: Leaves = [("a", 0), ("b", 4), ("c", 12)]
        .map(|(n, o)| (n.to_string(), o))
        .to_vec();
    assert_eq!((leaves, size), (want, 16));
}

#[test]
fn the_cost_model_counts_records_as_the_kernels_lay_them_out() {
    use crate::gpu_cost::kernels::{ACTIVE_ROW, ANCHOR_RECORD, LANE_RECORD, SCENE_RECORD};
    let shape = super::bindings::BatchShape {
        scenes: 1,
        modes: 1,
        steps: 1,
        segments: 1,
        embed_dim: 1,
        max_iterations: 1,
        lane_points: 1,
        lane_boxes: 0,
        records: 1,
    };
    let bytes = |r: Resource| r.bytes(&shape, 1).unwrap();
    assert_eq!(bytes(Resource::Lanes), LANE_RECORD);
    assert_eq!(bytes(Resource::Scenes), SCENE_RECORD);
    assert_eq!(bytes(Resource::Anchors), ANCHOR_RECORD);
    assert_eq!(bytes(Resource::ActiveScenes), ACTIVE_ROW);
}
