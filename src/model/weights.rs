//! All parameters of the refinement model under their official names. One table (`visit`) maps
//! every parameter to its name and shape; loading, saving and counting all walk that table, so a
//! name can never be spelled two ways.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use super::config::{HIDDEN, ModelConfig};
use super::joint::{FAMILY_KEY, InteractionBlock, ModelFamily};
use super::layers::{GruCell, LayerNorm, Linear, Mlp};
use crate::tensor_file::{FileError, TensorFile, TensorProblem, TensorSource, TensorWriter};

/// The prefix an official Lightning checkpoint puts before every name.
pub const CHECKPOINT_PREFIX: &str = "target_encoder.";

/// One anchor-segment encoder block (`target_al_encoder.<s>`, the official `ALEncoderWithAo`).
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentBlock {
    /// `lane_embed.module_list.{0,1,2}`: for the lane vector, the point-minus-anchor vector and
    /// the origin-minus-anchor vector, each rotated into the anchor frame.
    pub input_mlps: [Mlp; 3],
    /// `is_intersection_embed` `[2, H]`.
    pub intersection_embed: Vec<f32>,
    /// `turn_direction_embed` `[3, H]`.
    pub turn_direction_embed: Vec<f32>,
    /// `traffic_control_embed` `[2, H]`.
    pub traffic_control_embed: Vec<f32>,
    /// `lane_embed.aggr_embed.0`, the first LayerNorm of the aggregation `aggr_embed.{0,2,3}`:
    /// LayerNorm -> ReLU -> Linear -> LayerNorm.
    pub aggr_norm_in: LayerNorm,
    /// `lane_embed.aggr_embed.2`, the Linear of the aggregation.
    pub aggr_linear: Linear,
    /// `lane_embed.aggr_embed.3`, the LayerNorm after it.
    pub aggr_norm_out: LayerNorm,
    /// `norm1`: LayerNorm of the mode state before attention.
    pub norm1: LayerNorm,
    /// `lin_q`: attention query from the normalised mode state.
    pub lin_q: Linear,
    /// `lin_k`: attention keys from the neighbours' edge embeddings.
    pub lin_k: Linear,
    /// `lin_v`: attention values from the neighbours' edge embeddings.
    pub lin_v: Linear,
    /// `lin_self`: the normalised state's own term of the gated update.
    pub lin_self: Linear,
    /// `lin_ih`: the update gate's term from the attention output.
    pub lin_ih: Linear,
    /// `lin_hh`: the update gate's term from the normalised state.
    pub lin_hh: Linear,
    /// `out_proj`: projects the gated update, added to the state.
    pub out_proj: Linear,
    /// `norm2`: LayerNorm before the feed-forward block.
    pub norm2: LayerNorm,
    /// `mlp.0` `[4H, H]`, the feed-forward's first Linear (then ReLU).
    pub ff_in: Linear,
    /// `mlp.3` `[H, 4H]`, the feed-forward's second Linear.
    pub ff_out: Linear,
}

impl SegmentBlock {
    fn zeros() -> Self {
        let h = HIDDEN;
        Self {
            input_mlps: [
                Mlp::zeros(2, h, h),
                Mlp::zeros(2, h, h),
                Mlp::zeros(2, h, h),
            ],
            intersection_embed: vec![0.0; 2 * h],
            turn_direction_embed: vec![0.0; 3 * h],
            traffic_control_embed: vec![0.0; 2 * h],
            aggr_norm_in: LayerNorm::zeros(h),
            aggr_linear: Linear::zeros(h, h),
            aggr_norm_out: LayerNorm::zeros(h),
            norm1: LayerNorm::zeros(h),
            lin_q: Linear::zeros(h, h),
            lin_k: Linear::zeros(h, h),
            lin_v: Linear::zeros(h, h),
            lin_self: Linear::zeros(h, h),
            lin_ih: Linear::zeros(h, h),
            lin_hh: Linear::zeros(h, h),
            out_proj: Linear::zeros(h, h),
            norm2: LayerNorm::zeros(h),
            ff_in: Linear::zeros(h, 4 * h),
            ff_out: Linear::zeros(4 * h, h),
        }
    }
}

/// Every parameter of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// The configuration (D, N, T, I and hyper-parameters) the parameters are shaped by.
    pub config: ModelConfig,
    /// `fc_encoder.0`: compresses the backbone embedding, `[H, D]`.
    pub fc_encoder: Linear,
    /// `pos_embed` `[I+1, 1, H]`, row-major.
    pub pos_embed: Vec<f32>,
    /// `target_al_encoder.<s>` for s = 0..N.
    pub blocks: Vec<SegmentBlock>,
    /// `refine_decoder.0.loc`: offsets of one segment, `[T/N * 2]`.
    pub offset_loc: Mlp,
    /// `refine_decoder.0.scale`: Laplace scales of one segment before ELU + 1 + 1e-3.
    pub offset_scale: Mlp,
    /// `refine_pi_decoder.0.pi`: mode logit.
    pub logit: Mlp,
    /// `refine_score_decoder.0`: GRU over the sequence of mode embeddings.
    pub score_gru: GruCell,
    /// `refine_score_decoder.1.pi`: quality score before `(tanh + 1) / 2`.
    pub score_head: Mlp,
    /// `interact_encoder.<s>` for s = 0..N in a joint model (docs/joint.md); empty in an
    /// official one.
    pub interaction: Vec<InteractionBlock>,
}

type Visitor<'a> = dyn FnMut(&str, &[usize], &mut Vec<f32>) + 'a;

fn visit_linear(v: &mut Visitor, name: &str, l: &mut Linear) {
    v(
        &format!("{name}.weight"),
        &[l.outputs, l.inputs],
        &mut l.weight,
    );
    v(&format!("{name}.bias"), &[l.outputs], &mut l.bias);
}

fn visit_norm(v: &mut Visitor, name: &str, n: &mut LayerNorm) {
    let width = n.weight.len();
    v(&format!("{name}.weight"), &[width], &mut n.weight);
    v(&format!("{name}.bias"), &[width], &mut n.bias);
}

fn visit_mlp(v: &mut Visitor, name: &str, m: &mut Mlp) {
    visit_linear(v, &format!("{name}.0"), &mut m.first);
    visit_norm(v, &format!("{name}.1"), &mut m.norm);
    visit_linear(v, &format!("{name}.3"), &mut m.second);
}

fn visit_interaction(v: &mut Visitor, name: &str, b: &mut InteractionBlock) {
    visit_mlp(v, &format!("{name}.edge_embed"), &mut b.edge_embed);
    visit_norm(v, &format!("{name}.norm"), &mut b.norm);
    visit_linear(v, &format!("{name}.lin_src"), &mut b.lin_src);
    visit_norm(v, &format!("{name}.edge_norm"), &mut b.edge_norm);
    visit_linear(v, &format!("{name}.lin_q"), &mut b.lin_q);
    visit_linear(v, &format!("{name}.lin_k"), &mut b.lin_k);
    visit_linear(v, &format!("{name}.lin_v"), &mut b.lin_v);
    visit_linear(v, &format!("{name}.lin_ih"), &mut b.lin_ih);
    visit_linear(v, &format!("{name}.lin_hh"), &mut b.lin_hh);
    // The projection has no bias: only its weight is a parameter.
    let out = &mut b.out_proj;
    v(
        &format!("{name}.out_proj.weight"),
        &[out.outputs, out.inputs],
        &mut out.weight,
    );
}

impl Weights {
    /// A model of the given configuration with every parameter zero.
    pub fn zeros(config: ModelConfig) -> Self {
        Self::zeros_of(config, ModelFamily::Official)
    }

    /// A model of `family` and the given configuration with every parameter zero.
    pub fn zeros_of(config: ModelConfig, family: ModelFamily) -> Self {
        let interaction = match family {
            ModelFamily::Official => Vec::new(),
            ModelFamily::Joint => (0..config.segments)
                .map(|_| InteractionBlock::zeros())
                .collect(),
        };
        let h = HIDDEN;
        let seg_out = 2 * config.steps_per_segment();
        Self {
            fc_encoder: Linear::zeros(config.embed_dim, h),
            pos_embed: vec![0.0; (config.iterations + 1) * h],
            blocks: (0..config.segments)
                .map(|_| SegmentBlock::zeros())
                .collect(),
            offset_loc: Mlp::zeros(h, h, seg_out),
            offset_scale: Mlp::zeros(h, h, seg_out),
            logit: Mlp::zeros(h, h, 1),
            score_gru: GruCell::zeros(h, h),
            score_head: Mlp::zeros(h, h, 1),
            interaction,
            config,
        }
    }

    /// The model family: joint where the weights hold interaction blocks.
    pub fn family(&self) -> ModelFamily {
        if self.interaction.is_empty() {
            ModelFamily::Official
        } else {
            ModelFamily::Joint
        }
    }

    /// Whether these are joint weights (docs/joint.md).
    pub fn is_joint(&self) -> bool {
        self.family() == ModelFamily::Joint
    }

    /// The official model inside these weights: the same parameters without the interaction
    /// blocks (what a joint model computes on scenes of one agent).
    pub fn official(&self) -> Weights {
        Weights {
            interaction: Vec::new(),
            ..self.clone()
        }
    }

    /// Walks every parameter with its official (bare) name and shape.
    pub fn visit(&mut self, v: &mut Visitor) {
        visit_linear(v, "fc_encoder.0", &mut self.fc_encoder);
        let rows = self.config.iterations + 1;
        v("pos_embed", &[rows, 1, HIDDEN], &mut self.pos_embed);
        for (s, b) in self.blocks.iter_mut().enumerate() {
            let p = format!("target_al_encoder.{s}");
            v(
                &format!("{p}.is_intersection_embed"),
                &[2, HIDDEN],
                &mut b.intersection_embed,
            );
            v(
                &format!("{p}.turn_direction_embed"),
                &[3, HIDDEN],
                &mut b.turn_direction_embed,
            );
            v(
                &format!("{p}.traffic_control_embed"),
                &[2, HIDDEN],
                &mut b.traffic_control_embed,
            );
            for (c, m) in b.input_mlps.iter_mut().enumerate() {
                visit_mlp(v, &format!("{p}.lane_embed.module_list.{c}"), m);
            }
            visit_norm(
                v,
                &format!("{p}.lane_embed.aggr_embed.0"),
                &mut b.aggr_norm_in,
            );
            visit_linear(
                v,
                &format!("{p}.lane_embed.aggr_embed.2"),
                &mut b.aggr_linear,
            );
            visit_norm(
                v,
                &format!("{p}.lane_embed.aggr_embed.3"),
                &mut b.aggr_norm_out,
            );
            visit_norm(v, &format!("{p}.norm1"), &mut b.norm1);
            visit_linear(v, &format!("{p}.lin_q"), &mut b.lin_q);
            visit_linear(v, &format!("{p}.lin_k"), &mut b.lin_k);
            visit_linear(v, &format!("{p}.lin_v"), &mut b.lin_v);
            visit_linear(v, &format!("{p}.lin_self"), &mut b.lin_self);
            visit_linear(v, &format!("{p}.lin_ih"), &mut b.lin_ih);
            visit_linear(v, &format!("{p}.lin_hh"), &mut b.lin_hh);
            visit_linear(v, &format!("{p}.out_proj"), &mut b.out_proj);
            visit_norm(v, &format!("{p}.norm2"), &mut b.norm2);
            visit_linear(v, &format!("{p}.mlp.0"), &mut b.ff_in);
            visit_linear(v, &format!("{p}.mlp.3"), &mut b.ff_out);
        }
        visit_mlp(v, "refine_decoder.0.loc", &mut self.offset_loc);
        visit_mlp(v, "refine_decoder.0.scale", &mut self.offset_scale);
        visit_mlp(v, "refine_pi_decoder.0.pi", &mut self.logit);
        let gru = &mut self.score_gru;
        let rows = 3 * HIDDEN;
        v(
            "refine_score_decoder.0.weight_ih_l0",
            &[rows, gru.input.inputs],
            &mut gru.input.weight,
        );
        v(
            "refine_score_decoder.0.weight_hh_l0",
            &[rows, HIDDEN],
            &mut gru.hidden.weight,
        );
        v(
            "refine_score_decoder.0.bias_ih_l0",
            &[rows],
            &mut gru.input.bias,
        );
        v(
            "refine_score_decoder.0.bias_hh_l0",
            &[rows],
            &mut gru.hidden.bias,
        );
        visit_mlp(v, "refine_score_decoder.1.pi", &mut self.score_head);
        // After every official parameter, so that a joint model initialised from a seed holds
        // the official model of that seed (`Weights::initialised` streams by position).
        for (s, b) in self.interaction.iter_mut().enumerate() {
            visit_interaction(v, &format!("interact_encoder.{s}"), b);
        }
    }

    /// Number of scalar parameters.
    pub fn parameter_count(&self) -> usize {
        let mut copy = self.clone();
        let mut count = 0;
        copy.visit(&mut |_, shape, _| count += shape.iter().product::<usize>());
        count
    }

    /// Reads a weight file (bare official names, or prefixed `target_encoder.`).
    pub fn load(path: &Path) -> Result<Self, FileError> {
        Self::from_file(&TensorFile::open(path)?)
    }

    /// Builds the model from a parsed file, checking every name and shape.
    pub fn from_file(file: &TensorFile) -> Result<Self, FileError> {
        Self::from_tensors(file)
    }

    /// Builds the model from named tensors (a file, or an embedder's arrays such as a PyTorch
    /// `state_dict`), checking every name and shape.
    pub fn from_tensors(file: &dyn TensorSource) -> Result<Self, FileError> {
        let stored = file.names();
        let names: BTreeMap<&str, &str> = stored
            .iter()
            .map(|n| (n.strip_prefix(CHECKPOINT_PREFIX).unwrap_or(n), n.as_str()))
            .collect();
        let config = infer_config(file, &names)?;
        let family = family_of(file)?;
        let mut weights = Self::zeros_of(config, family);
        let mut used = BTreeSet::new();
        let mut first_error: Option<FileError> = None;
        weights.visit(&mut |name, shape, data| {
            if first_error.is_some() {
                return;
            }
            match read_param(file, &names, name, shape) {
                Ok(values) => {
                    *data = values;
                    used.insert(name.to_string());
                }
                Err(e) => first_error = Some(e),
            }
        });
        if let Some(e) = first_error {
            return Err(e);
        }
        if let Some((bare, stored)) = names.iter().find(|(bare, _)| !used.contains(**bare)) {
            let shape = file.shape(stored).unwrap_or_default();
            let problem =
                if family == ModelFamily::Official && bare.starts_with("interact_encoder.") {
                    format!(
                        "unexpected tensor of shape {shape:?}: a parameter of the joint model, but \
                     the file's metadata does not say `{FAMILY_KEY} = joint`"
                    )
                } else {
                    format!("unexpected tensor of shape {shape:?}: not a parameter of this model")
                };
            return Err(TensorProblem::new(*stored, problem).in_file(file.label()));
        }
        Ok(weights)
    }

    /// All parameters and the hyper-parameters as metadata, ready to write.
    pub fn to_writer(&self) -> TensorWriter {
        let mut writer = TensorWriter::new();
        let mut copy = self.clone();
        copy.visit(&mut |name, shape, data| {
            writer.f32(name, shape, data);
        });
        let c = &self.config;
        writer
            .metadata("r_lo", c.r_lo.to_string())
            .metadata("r_hi", c.r_hi.to_string())
            .metadata("radius_decay", c.radius_decay.to_string())
            .metadata("num_heads", c.num_heads.to_string());
        if let Some(k) = c.num_modes {
            writer.metadata("num_modes", k.to_string());
        }
        if self.is_joint() {
            writer.metadata(FAMILY_KEY, ModelFamily::Joint.name());
        }
        writer
    }
}

/// The family the metadata `model` names (absent: official).
fn family_of(file: &dyn TensorSource) -> Result<ModelFamily, FileError> {
    match file.metadata().get(FAMILY_KEY) {
        None => Ok(ModelFamily::Official),
        Some(text) => ModelFamily::parse(text).ok_or_else(|| FileError::Metadata {
            path: file.label().to_string(),
            key: FAMILY_KEY.to_string(),
            problem: format!("`{text}` names no model family (expected official or joint)"),
        }),
    }
}

fn read_param(
    file: &dyn TensorSource,
    names: &BTreeMap<&str, &str>,
    name: &str,
    shape: &[usize],
) -> Result<Vec<f32>, FileError> {
    let Some(stored) = names.get(name) else {
        let problem = format!("missing; the model needs a tensor of shape {shape:?}");
        return Err(TensorProblem::new(name, problem).in_file(file.label()));
    };
    let tensor = file.f32(stored)?;
    if tensor.shape != shape {
        let problem = format!("shape {:?}, but the model needs {:?}", tensor.shape, shape);
        return Err(TensorProblem::new(*stored, problem).in_file(file.label()));
    }
    if let Some(bad) = tensor.data.iter().position(|v| !v.is_finite()) {
        let problem = format!("element {bad} is {}", tensor.data[bad]);
        return Err(TensorProblem::new(*stored, problem).in_file(file.label()));
    }
    Ok(tensor.data)
}

/// D, N, T and I from the shapes (docs/model.md) and the hyper-parameters from the metadata.
fn infer_config(
    file: &dyn TensorSource,
    names: &BTreeMap<&str, &str>,
) -> Result<ModelConfig, FileError> {
    let label = file.label();
    let shape_of = |bare: &str, dims: usize, what: &str| -> Result<Vec<usize>, FileError> {
        let stored = names.get(bare).copied().unwrap_or(bare);
        let Some(shape) = file.shape(stored) else {
            let problem = format!("missing; it gives the model's {what}");
            return Err(TensorProblem::new(bare, problem).in_file(label));
        };
        if shape.len() != dims {
            let problem = format!(
                "shape {shape:?} has {} dimensions, expected {dims}",
                shape.len()
            );
            return Err(TensorProblem::new(stored, problem).in_file(label));
        }
        Ok(shape.to_vec())
    };
    let bad = |tensor: &str, problem: String| TensorProblem::new(tensor, problem).in_file(label);

    let fc = shape_of("fc_encoder.0.weight", 2, "embedding size D")?;
    if fc[0] != HIDDEN || fc[1] == 0 {
        return Err(bad(
            "fc_encoder.0.weight",
            format!("shape {fc:?}, expected [{HIDDEN}, D] with D > 0"),
        ));
    }
    let segments = names
        .keys()
        .filter_map(|n| {
            n.strip_prefix("target_al_encoder.")?
                .split('.')
                .next()?
                .parse::<usize>()
                .ok()
        })
        .max()
        .map_or(0, |s| s + 1);
    if segments == 0 {
        let problem =
            "missing; no `target_al_encoder.<s>` block found, so the segment count N is unknown";
        return Err(bad("target_al_encoder.0.lin_q.weight", problem.to_string()));
    }
    let loc = shape_of("refine_decoder.0.loc.3.weight", 2, "steps per segment T/N")?;
    if loc[0] < 4 || loc[0] % 2 != 0 {
        let problem = format!("shape {loc:?}: rows must be 2 * T/N with T/N >= 2");
        return Err(bad("refine_decoder.0.loc.3.weight", problem));
    }
    let pos = shape_of("pos_embed", 3, "iteration count I")?;
    if pos[0] < 2 {
        return Err(bad(
            "pos_embed",
            format!("shape {pos:?}: needs I + 1 >= 2 rows"),
        ));
    }

    let meta = |key: &str, default: f32| -> Result<f32, FileError> {
        match file.metadata().get(key) {
            None => Ok(default),
            Some(text) => text
                .trim()
                .parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| FileError::Metadata {
                    path: label.to_string(),
                    key: key.to_string(),
                    problem: format!("`{text}` is not a finite number"),
                }),
        }
    };
    let num_heads = meta("num_heads", 8.0)?;
    if num_heads < 1.0 || num_heads.fract() != 0.0 || HIDDEN % (num_heads as usize) != 0 {
        return Err(FileError::Metadata {
            path: label.to_string(),
            key: "num_heads".to_string(),
            problem: format!("{num_heads} does not divide the hidden width {HIDDEN}"),
        });
    }
    let config = ModelConfig {
        embed_dim: fc[1],
        segments,
        future_steps: segments * loc[0] / 2,
        iterations: pos[0] - 1,
        num_heads: num_heads as usize,
        r_lo: meta("r_lo", 2.0)?,
        r_hi: meta("r_hi", 10.0)?,
        radius_decay: meta("radius_decay", 0.8)?,
        num_modes: match file.metadata().get("num_modes") {
            None => None,
            Some(text) => Some(
                text.trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|&k| k > 0)
                    .ok_or_else(|| FileError::Metadata {
                        path: label.to_string(),
                        key: "num_modes".to_string(),
                        problem: format!("`{text}` is not a positive integer"),
                    })?,
            ),
        },
    };
    if !(config.r_lo > 0.0 && config.r_lo <= config.r_hi) {
        return Err(FileError::Metadata {
            path: label.to_string(),
            key: "r_lo".to_string(),
            problem: format!(
                "radii must satisfy 0 < r_lo <= r_hi, got {} and {}",
                config.r_lo, config.r_hi
            ),
        });
    }
    Ok(config)
}
