// The rest of a segment block and its decoders (docs/model.md iteration step 3, after `m`), one
// workgroup per (mode, active scene), one invocation per channel:
//   g = sigmoid(lin_ih(m) + lin_hh(xn)), u = m + g (lin_self(xn) - m), x += out_proj(u),
//   x += ff_out(ReLU(ff_in(norm2(x)))); then from x + pos_embed[i+1] the offsets `loc` and the
//   Laplace scales ELU(.) + 1 + 1e-3 of this segment's T/N steps. The offsets are added to the
//   trajectory in place (every anchor of the iteration was taken before the first block ran).
// Dispatcher: src/gpu/update.rs.

// MIN_SCALE: the generated prelude (src/gpu/prelude.rs).

struct UpdateParams {
    modes: u32,              // K
    steps: u32,              // T
    segment: u32,            // s
    steps_per_segment: u32,  // T / N
    pos_embed: u32,          // offset of pos_embed[0], words (row i + 1 per active entry)
    pad0: u32,
    pad1: u32,
    pad2: u32,
    norm1: NormAt,
    lin_self: LinearAt,
    lin_ih: LinearAt,
    lin_hh: LinearAt,
    out_proj: LinearAt,
    norm2: NormAt,
    ff_in: LinearAt,
    ff_out: LinearAt,
    loc: MlpAt,
    scale: MlpAt,
}

@group(0) @binding(0) var<uniform> params: UpdateParams;
@group(0) @binding(2) var<storage, read> active_scenes: array<ActiveRow>;      // [A]
@group(0) @binding(3) var<storage, read> attended: array<f32>;         // [A, K, H]
@group(0) @binding(4) var<storage, read_write> state_x: array<f32>;    // [S, K, H]
@group(0) @binding(5) var<storage, read_write> traj: array<f32>;       // [S, K, T, 2]
@group(0) @binding(6) var<storage, read_write> scale: array<f32>;      // [S, K, T, 2]

// Stages the hidden layer of decoder `mlp` applied to `din`.
fn decoder_hidden(mlp: MlpAt, din: f32, lid: u32) -> f32 {
    stage(din, lid);
    let hidden = mlp_hidden(mlp, lid);
    stage(hidden, lid);
    return hidden;
}

@compute @workgroup_size(CHANNELS)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let slot = wg.y;
    let entry = active_scenes[slot];
    let row = entry.row * params.modes + mode;
    let x = state_x[row * HIDDEN + lid];
    let m = attended[(slot * params.modes + mode) * HIDDEN + lid];

    // Gated update.
    let xn = layer_norm(x, lid, params.norm1);
    stage(m, lid);
    let gate_m = linear_out(params.lin_ih, lid);
    stage(xn, lid);
    let gate_x = linear_out(params.lin_hh, lid);
    let own = linear_out(params.lin_self, lid);
    let u = m + sigmoid(gate_m + gate_x) * (own - m);
    stage(u, lid);
    let x1 = x + linear_out(params.out_proj, lid);

    // Feed-forward block.
    let xn2 = layer_norm(x1, lid, params.norm2);
    stage(xn2, lid);
    var hidden: array<f32, 4>;
    for (var r = 0u; r < 4u; r = r + 1u) {
        hidden[r] = max(linear_out(params.ff_in, r * HIDDEN + lid), 0.0);
    }
    workgroupBarrier();
    for (var r = 0u; r < 4u; r = r + 1u) {
        staged[r * 16u + lid / 4u][lid % 4u] = hidden[r];
    }
    workgroupBarrier();
    let x2 = x1 + linear_out(params.ff_out, lid);
    state_x[row * HIDDEN + lid] = x2;

    // Offsets and scales of steps [s T/N, (s+1) T/N).
    let din = x2 + weights[params.pos_embed + (entry.iteration + 1u) * HIDDEN + lid];
    let outputs = 2u * params.steps_per_segment;
    let first = (row * params.steps + params.segment * params.steps_per_segment) * 2u;
    decoder_hidden(params.loc, din, lid);
    for (var o = lid; o < outputs; o = o + CHANNELS) {
        traj[first + o] += linear_out(params.loc.second, o);
    }
    decoder_hidden(params.scale, din, lid);
    for (var o = lid; o < outputs; o = o + CHANNELS) {
        let v = linear_out(params.scale.second, o);
        var elu = v;
        if (v <= 0.0) {
            elu = exp(v) - 1.0;
        }
        scale[first + o] = elu + 1.0 + MIN_SCALE;
    }
}
