//! What the kernels bind, described once: every buffer a kernel can see has an identity
//! (`Resource`, with the name WGSL declares it under), and each kernel lists its bindings as
//! (binding number, resource, access). Bind-group layouts, bind groups and the check against
//! the WGSL source (`check`, run by the tests on every kernel) all read that one table, so two
//! same-sized buffers swapped in a list fail a test instead of computing wrong numbers.
//! `workgroup_bytes` derives a kernel's workgroup memory from its source. Each per-batch
//! resource knows its size from the batch's shape (`Resource::bytes`).

use super::interact::JointSlot;
use super::upload::{ActiveRow, AnchorRecord, LaneRecord, SceneRecord};
use crate::error::{Error, Result};
use crate::model::HIDDEN;

/// Bytes reserved per params record in the params buffer (a multiple of every adapter's
/// uniform offset alignment, which WebGPU caps at 256).
pub const PARAMS_RECORD: u64 = 512;

/// The sizes of the batch being run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchShape {
    /// Rows of the per-agent buffers (`S` in the layouts here): every agent of every scene, one
    /// per scene in a one-agent batch. The lane points are per scene (`lane_points`).
    pub scenes: usize,
    pub modes: usize,
    pub steps: usize,
    pub segments: usize,
    pub embed_dim: usize,
    pub max_iterations: usize,
    pub lane_points: usize,
    /// Box records of the retrieval's hierarchies after the lane points (`upload::box_records`).
    pub lane_boxes: usize,
    /// Params records one submission writes (an iteration's ops, `ops::Op::iteration`).
    pub records: usize,
}

/// A buffer the kernels bind, by what it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Resource {
    /// The kernel's params record (`PARAMS_RECORD` window).
    Params,
    /// Every parameter, as f32 words.
    Weights,
    /// The same buffer read as vec4s.
    Weights4,
    /// One segment block's per-neighbour parameters (a uniform window).
    NeighbourWeights,
    /// `[P]` lane-point records, then every scene's retrieval box hierarchy (`Lane` records,
    /// `upload::lane_records`).
    Lanes,
    /// `[S]` scene records (origin, rotation, lane range).
    Scenes,
    /// `[A, N, K]` anchor records of the iteration.
    Anchors,
    /// `[A]` the rows still refining, each with its iteration (`upload::ActiveRow`).
    ActiveScenes,
    /// `[S, K, D]` backbone embeddings.
    Embed,
    /// `[S, K, T, 2]` trajectories, agent frame.
    Traj,
    /// `[S, K, T, 2]` Laplace scales.
    Scale,
    /// `[S, K, H]` query states.
    StateX,
    /// `[S, K, H]` quality-score GRU states.
    StateH,
    /// `[S, K]` logits.
    Pi,
    /// Initial scores `[S, K]`, or an iteration's `[A, K]` scores then `[A, K]` logits.
    Scores,
    /// `[A, K, H]` attention outputs of the segment block run.
    Attended,
    /// `[S, I', N, K]` neighbours retrieved per anchor.
    Edges,
    /// `[A]` joint slot records (the joint model: which active slots share a scene).
    JointSlots,
}

impl Resource {
    /// The resources that live per batch (grow buffers); the weights are uploaded once.
    pub const BATCH: [Resource; 15] = [
        Resource::Params,
        Resource::Lanes,
        Resource::Scenes,
        Resource::Anchors,
        Resource::ActiveScenes,
        Resource::Embed,
        Resource::Traj,
        Resource::Scale,
        Resource::StateX,
        Resource::StateH,
        Resource::Pi,
        Resource::Scores,
        Resource::Attended,
        Resource::Edges,
        Resource::JointSlots,
    ];

    /// Whether its rows are an iteration's active scenes, in active-list order (else the
    /// batch's scenes).
    pub fn per_active(self) -> bool {
        matches!(
            self,
            Self::Anchors | Self::Attended | Self::Scores | Self::JointSlots
        )
    }

    /// Its bytes over `rows` rows of a batch shaped `shape` (the batch's scenes for a buffer's
    /// size; an iteration's active scenes for what it writes of a `per_active` one); `None` for
    /// the weights, whose size is the model's.
    pub fn bytes(self, shape: &BatchShape, rows: usize) -> Option<u64> {
        let r = rows as u64;
        let (k, t, n) = (
            shape.modes as u64,
            shape.steps as u64,
            shape.segments as u64,
        );
        let (h, d, i) = (
            HIDDEN as u64,
            shape.embed_dim as u64,
            shape.max_iterations as u64,
        );
        let f32 = 4;
        Some(match self {
            Self::Weights | Self::Weights4 | Self::NeighbourWeights => return None,
            Self::Params => shape.records as u64 * PARAMS_RECORD,
            Self::Lanes => {
                (shape.lane_points + shape.lane_boxes) as u64 * size_of::<LaneRecord>() as u64
            }
            Self::Scenes => r * size_of::<SceneRecord>() as u64,
            Self::Anchors => r * n * k * size_of::<AnchorRecord>() as u64,
            Self::ActiveScenes => r * size_of::<ActiveRow>() as u64,
            Self::Embed => r * k * d * f32,
            Self::Traj | Self::Scale => r * k * t * 2 * f32,
            Self::StateX | Self::StateH | Self::Attended => r * k * h * f32,
            Self::Pi => r * k * f32,
            // Scores then logits (start: the scores only).
            Self::Scores => 2 * r * k * f32,
            Self::Edges => r * i * n * k * f32,
            Self::JointSlots => r * size_of::<JointSlot>() as u64,
        })
    }

    /// The variable the WGSL sources declare for it.
    pub fn wgsl_name(self) -> &'static str {
        match self {
            Self::Params => "params",
            Self::Weights => "weights",
            Self::Weights4 => "weights4",
            Self::NeighbourWeights => "nw",
            Self::Lanes => "lanes",
            Self::Scenes => "scenes",
            Self::Anchors => "anchors",
            Self::ActiveScenes => "active_scenes",
            Self::Embed => "embed",
            Self::Traj => "traj",
            Self::Scale => "scale",
            Self::StateX => "state_x",
            Self::StateH => "state_h",
            Self::Pi => "pi",
            Self::Scores => "scores",
            Self::Attended => "attended",
            Self::Edges => "edges",
            Self::JointSlots => "joint_slots",
        }
    }
}

/// How a kernel sees one binding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// A uniform window of `bytes` at a dynamic offset (the params records, a weight block).
    Window { bytes: u64 },
    /// A storage buffer the kernel only reads.
    Read,
    /// A storage buffer the kernel writes.
    Write,
}

/// One entry of a kernel's binding table (group 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Binding {
    pub at: u32,
    pub resource: Resource,
    pub access: Access,
}

/// Binding `at`: `resource`, only read.
pub const fn read(at: u32, resource: Resource) -> Binding {
    Binding {
        at,
        resource,
        access: Access::Read,
    }
}

/// Binding `at`: `resource`, written.
pub const fn write(at: u32, resource: Resource) -> Binding {
    Binding {
        at,
        resource,
        access: Access::Write,
    }
}

/// Binding `at`: a `bytes` window of `resource` at a dynamic offset.
pub const fn window(at: u32, resource: Resource, bytes: u64) -> Binding {
    Binding {
        at,
        resource,
        access: Access::Window { bytes },
    }
}

fn parse(label: &str, source: &str) -> Result<naga::Module> {
    naga::front::wgsl::parse_str(source).map_err(|e| {
        Error::Device(format!(
            "the `{label}` kernel's WGSL does not parse: {}",
            e.emit_to_string(source)
        ))
    })
}

/// `check` and `workgroup_bytes` of a kernel's source, parsed once: the workgroup bytes when
/// the table matches.
pub fn inspect(
    label: &str,
    source: &str,
    bindings: &[Binding],
    overrides: &[(&str, f64)],
) -> Result<u32> {
    let module = parse(label, source)?;
    check_module(label, &module, bindings)?;
    workgroup_bytes_of(label, &module, overrides)
}

/// Checks `bindings` against what `source` declares in group 0: the same binding numbers, each
/// under its resource's name, uniform for windows, read-only storage for `Read`, read-write for
/// `Write`. The error names the kernel, the binding and both sides.
#[cfg(test)]
pub fn check(label: &str, source: &str, bindings: &[Binding]) -> Result<()> {
    check_module(label, &parse(label, source)?, bindings)
}

fn check_module(label: &str, module: &naga::Module, bindings: &[Binding]) -> Result<()> {
    let mut declared: Vec<(u32, String, Access)> = Vec::new();
    for (_, var) in module.global_variables.iter() {
        let Some(rb) = &var.binding else { continue };
        let name = var.name.clone().unwrap_or_default();
        if rb.group != 0 {
            return Err(Error::Device(format!(
                "`{label}`: `{name}` is in group {}; the kernels use group 0 only",
                rb.group
            )));
        }
        let access = match var.space {
            naga::AddressSpace::Uniform => Access::Window { bytes: 0 },
            naga::AddressSpace::Storage { access }
                if access.contains(naga::StorageAccess::STORE) =>
            {
                Access::Write
            }
            naga::AddressSpace::Storage { .. } => Access::Read,
            other => {
                return Err(Error::Device(format!(
                    "`{label}`: binding {} (`{name}`) is in address space {other:?}",
                    rb.binding
                )));
            }
        };
        declared.push((rb.binding, name, access));
    }
    let same_kind = |a: Access, b: Access| match (a, b) {
        (Access::Window { .. }, Access::Window { .. }) => true,
        _ => a == b,
    };
    for b in bindings {
        let Some((_, name, access)) = declared.iter().find(|d| d.0 == b.at) else {
            return Err(Error::Device(format!(
                "`{label}`: the table binds {:?} at {}, which the WGSL does not declare",
                b.resource, b.at
            )));
        };
        if name != b.resource.wgsl_name() || !same_kind(*access, b.access) {
            return Err(Error::Device(format!(
                "`{label}`: binding {} is `{name}` ({access:?}) in the WGSL, but the table puts \
                 {:?} ({:?}, WGSL name `{}`) there",
                b.at,
                b.resource,
                b.access,
                b.resource.wgsl_name()
            )));
        }
    }
    if let Some((at, name, _)) = declared
        .iter()
        .find(|d| !bindings.iter().any(|b| b.at == d.0))
    {
        return Err(Error::Device(format!(
            "`{label}`: the WGSL declares `{name}` at binding {at}, which the table leaves out"
        )));
    }
    Ok(())
}

/// The workgroup memory `source` declares, bytes: every `var<workgroup>` rounded up to 16 bytes,
/// as WebGPU counts it against `max_compute_workgroup_storage_size`; array sizes that are
/// override expressions are evaluated with the values in `overrides` (what the pipeline sets).
pub fn workgroup_bytes(label: &str, source: &str, overrides: &[(&str, f64)]) -> Result<u32> {
    workgroup_bytes_of(label, &parse(label, source)?, overrides)
}

fn workgroup_bytes_of(
    label: &str,
    module: &naga::Module,
    overrides: &[(&str, f64)],
) -> Result<u32> {
    let ctx = module.to_ctx();
    let mut total = 0u64;
    for (_, var) in module.global_variables.iter() {
        if var.space != naga::AddressSpace::WorkGroup {
            continue;
        }
        let bytes = match module.types[var.ty].inner {
            naga::TypeInner::Array {
                size: naga::ArraySize::Pending(count),
                stride,
                ..
            } => {
                let n = module.overrides[count]
                    .init
                    .and_then(|e| evaluate(module, e, overrides))
                    .ok_or_else(|| {
                        Error::Device(format!(
                            "`{label}`: the size of workgroup array `{}` is not an expression of \
                             known constants",
                            var.name.as_deref().unwrap_or("?")
                        ))
                    })?;
                u64::from(stride) * n
            }
            ref inner => u64::from(inner.size(ctx)),
        };
        total += bytes.next_multiple_of(16);
    }
    u32::try_from(total)
        .map_err(|_| Error::Device(format!("`{label}`: {total} bytes of workgroup memory")))
}

/// The value of an integer constant or override expression: literals, constants, overrides (the
/// value in `overrides`, else the default) and `+ - * /` of those.
fn evaluate(
    module: &naga::Module,
    e: naga::Handle<naga::Expression>,
    overrides: &[(&str, f64)],
) -> Option<u64> {
    use naga::{BinaryOperator as Op, Expression, Literal};
    match &module.global_expressions[e] {
        Expression::Literal(Literal::U32(v)) => Some(u64::from(*v)),
        Expression::Literal(Literal::I32(v)) => u64::try_from(*v).ok(),
        Expression::Literal(Literal::AbstractInt(v)) => u64::try_from(*v).ok(),
        Expression::Constant(c) => evaluate(module, module.constants[*c].init, overrides),
        Expression::Override(o) => {
            let o = &module.overrides[*o];
            let set = o
                .name
                .as_deref()
                .and_then(|name| overrides.iter().find(|(n, _)| *n == name));
            match set {
                Some(&(_, v)) if v >= 0.0 && v.fract() == 0.0 => Some(v as u64),
                Some(_) => None,
                None => evaluate(module, o.init?, overrides),
            }
        }
        Expression::Binary { op, left, right } => {
            let (l, r) = (
                evaluate(module, *left, overrides)?,
                evaluate(module, *right, overrides)?,
            );
            match op {
                Op::Add => l.checked_add(r),
                Op::Subtract => l.checked_sub(r),
                Op::Multiply => l.checked_mul(r),
                Op::Divide => l.checked_div(r),
                _ => None,
            }
        }
        _ => None,
    }
}

/// `source` parsed, for the tests that read its structs.
#[cfg(test)]
pub fn parse_for_tests(source: &str) -> naga::Module {
    parse("test", source).unwrap_or_else(|e| panic!("{e}"))
}

/// The size of the struct named `name` in `source`, bytes (to check a params mirror).
#[cfg(test)]
pub fn struct_bytes(label: &str, source: &str, name: &str) -> Result<u32> {
    let module = parse(label, source)?;
    module
        .types
        .iter()
        .find(|(_, ty)| ty.name.as_deref() == Some(name))
        .map(|(_, ty)| ty.inner.size(module.to_ctx()))
        .ok_or_else(|| Error::Device(format!("`{label}`: no struct `{name}` in the WGSL")))
}

#[cfg(test)]
mod tests {
    use super::super::{anchors, attend, head, interact, start, update};
    use super::*;
    use crate::model::{ModelConfig, Weights};

    /// Every kernel the backend can build, as it builds them.
    fn every_kernel() -> Vec<super::super::pipelines::KernelSpec> {
        let weights = Weights::initialised(ModelConfig::for_tests(30, 3), 7);
        let mut specs = vec![
            start::spec(),
            anchors::spec(),
            attend::tiled_spec(false, attend::Tile::Rows64),
            attend::tiled_spec(true, attend::Tile::Rows64),
            attend::tiled_spec(false, attend::Tile::Rows32),
            attend::tiled_spec(true, attend::Tile::Rows32),
            update::spec(),
            head::spec(),
            interact::spec(),
            interact::apply_spec(),
        ];
        specs.push(
            attend::per_neighbour_spec(&weights.blocks[0], weights.config.num_heads).unwrap(),
        );
        specs
    }

    #[test]
    fn every_kernel_table_matches_its_wgsl() {
        for spec in every_kernel() {
            check(spec.label, &spec.source, spec.bindings).unwrap_or_else(|e| panic!("{e}"));
        }
    }

    #[test]
    fn every_kernel_validates() {
        use naga::valid::{Capabilities, ValidationFlags, Validator};
        for spec in every_kernel() {
            let module = parse(spec.label, &spec.source).unwrap_or_else(|e| panic!("{e}"));
            Validator::new(ValidationFlags::all(), Capabilities::all())
                .validate(&module)
                .unwrap_or_else(|e| panic!("`{}`: {}", spec.label, e.emit_to_string(&spec.source)));
        }
    }

    #[test]
    fn a_swapped_or_missing_binding_is_named() {
        let spec = update::spec();
        // traj and scale have the same size: swapping them passes wgpu's validation.
        let mut swapped = spec.bindings.to_vec();
        let (t, s) = (
            swapped
                .iter()
                .position(|b| b.resource == Resource::Traj)
                .unwrap(),
            swapped
                .iter()
                .position(|b| b.resource == Resource::Scale)
                .unwrap(),
        );
        let (at_t, at_s) = (swapped[t].at, swapped[s].at);
        swapped[t].at = at_s;
        swapped[s].at = at_t;
        let err = check("update", &spec.source, &swapped)
            .unwrap_err()
            .to_string();
        assert!(err.contains("`scale`") && err.contains("Traj"), "{err}");

        let mut read_only = spec.bindings.to_vec();
        read_only[t].access = Access::Read;
        let err = check("update", &spec.source, &read_only)
            .unwrap_err()
            .to_string();
        assert!(err.contains("binding 5") && err.contains("Write"), "{err}");

        let short: Vec<Binding> = spec
            .bindings
            .iter()
            .copied()
            .filter(|b| b.at != 9)
            .collect();
        let err = check("update", &spec.source, &short)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`weights4`") && err.contains("leaves out"),
            "{err}"
        );
    }

    #[test]
    fn params_mirrors_have_the_size_of_their_wgsl_structs() {
        let sizes = [
            (
                "StartParams",
                start::spec(),
                size_of::<start::StartParams>(),
            ),
            (
                "AnchorsParams",
                anchors::spec(),
                size_of::<anchors::AnchorsParams>(),
            ),
            (
                "AttendParams",
                attend::tiled_spec(false, attend::Tile::Rows64),
                size_of::<attend::AttendParams>(),
            ),
            (
                "UpdateParams",
                update::spec(),
                size_of::<update::UpdateParams>(),
            ),
            ("HeadParams", head::spec(), size_of::<head::HeadParams>()),
            (
                "InteractParams",
                interact::spec(),
                size_of::<interact::InteractParams>(),
            ),
            (
                "JointSlot",
                interact::spec(),
                size_of::<interact::JointSlot>(),
            ),
            (
                "ApplyParams",
                interact::apply_spec(),
                size_of::<interact::ApplyParams>(),
            ),
        ];
        for (name, spec, rust) in sizes {
            let wgsl = struct_bytes(spec.label, &spec.source, name).unwrap();
            assert_eq!(wgsl as usize, rust, "{name}");
        }
    }

    #[test]
    fn workgroup_memory_is_read_from_the_source() {
        let wgsl = "override N: u32 = 4u;\nconst M: u32 = 3u;\n\
                    var<workgroup> a: array<vec4<f32>, N * 2u>;\n\
                    var<workgroup> b: array<u32, M>;\nvar<workgroup> c: f32;\n\
                    @compute @workgroup_size(1) fn main() { a[0].x = c + f32(b[0]); }";
        // a: 16 x 2N; b: 12 -> 16; c: 4 -> 16.
        assert_eq!(workgroup_bytes("t", wgsl, &[]).unwrap(), 16 * 8 + 16 + 16);
        assert_eq!(
            workgroup_bytes("t", wgsl, &[("N", 8.0)]).unwrap(),
            16 * 16 + 32
        );
        // The tiled kernel's arrays (without subgroups: the row partials too).
        let overrides = super::super::pipelines::OVERRIDES;
        let bytes = |subgroups, tile| {
            let spec = attend::tiled_spec(subgroups, tile);
            workgroup_bytes("attend", &spec.source, &overrides).unwrap()
        };
        let (a, b) = (
            bytes(false, attend::Tile::Rows64),
            bytes(true, attend::Tile::Rows64),
        );
        let (a32, b32) = (
            bytes(false, attend::Tile::Rows32),
            bytes(true, attend::Tile::Rows32),
        );
        assert_eq!(a - b, 2048);
        assert_eq!(a32 - b32, 1024);
        // The per-neighbour kernel and the 32-row tiled one fit WebGPU's default 16 KiB; the
        // 64-row tiled one does not.
        let weights = Weights::initialised(ModelConfig::for_tests(30, 3), 7);
        let per_neighbour = attend::per_neighbour_spec(&weights.blocks[0], 8).unwrap();
        let c = workgroup_bytes("attend", &per_neighbour.source, &overrides).unwrap();
        eprintln!(
            "workgroup bytes: tiled {a} ({b} with subgroup row sums), 32-row tiles {a32} ({b32}), \
             per-neighbour {c}"
        );
        let default = wgpu::Limits::default().max_compute_workgroup_storage_size;
        assert!(
            c <= default && a32 <= default && a > default,
            "{c} {a32} {a}"
        );
    }
}
