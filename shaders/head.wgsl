// End of an iteration (docs/model.md iteration steps 4 and 6) per (mode, active scene), one
// invocation per channel: the logit pi = MLP_pi(x + pos_embed[i+1]), the score GRU step
// h = GRU(x, h), and the quality score q = (tanh(MLP_q(h + pos_embed[i+1])) + 1) / 2; the scores
// and a copy of the logits are written compactly, [A, K] each, for the scheduler to read back.
// Dispatcher: src/gpu/head.rs.

struct HeadParams {
    modes: u32,      // K
    pos_embed: u32,  // offset of pos_embed[0], words (row i + 1 per active entry's iteration i)
    active_count: u32,  // A
    pad0: u32,
    logit: MlpAt,
    gru_input: LinearAt,
    gru_hidden: LinearAt,
    score: MlpAt,
}

@group(0) @binding(0) var<uniform> params: HeadParams;
@group(0) @binding(2) var<storage, read> active_scenes: array<ActiveRow>;     // [A]
@group(0) @binding(3) var<storage, read> state_x: array<f32>;         // [S, K, H]
@group(0) @binding(4) var<storage, read_write> state_h: array<f32>;   // [S, K, H]
@group(0) @binding(5) var<storage, read_write> pi: array<f32>;        // [S, K]
@group(0) @binding(6) var<storage, read_write> scores: array<f32>;    // [A, K] scores, [A, K] pi

@compute @workgroup_size(CHANNELS)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let slot = wg.y;
    let entry = active_scenes[slot];
    let row = entry.row * params.modes + mode;
    let x = state_x[row * HIDDEN + lid];
    let pos = weights[params.pos_embed + (entry.iteration + 1u) * HIDDEN + lid];

    stage(x + pos, lid);
    let hidden = mlp_hidden(params.logit, lid);
    stage(hidden, lid);
    if (lid == 0u) {
        let logit = linear_out(params.logit.second, 0u);
        pi[row] = logit;
        scores[(params.active_count + slot) * params.modes + mode] = logit;
    }
    let h = gru_step(params.gru_input, params.gru_hidden, x, state_h[row * HIDDEN + lid], lid);
    state_h[row * HIDDEN + lid] = h;
    let q = quality(params.score, h, pos, lid);
    if (lid == 0u) {
        scores[slot * params.modes + mode] = q;
    }
}
