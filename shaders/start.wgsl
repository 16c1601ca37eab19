// Step 0 (docs/model.md): e0 = fc_encoder(embed) per (scene, mode); x = e0; the score GRU's first
// state h = GRU(e0, 0); the initial quality score q0 = (tanh(MLP_q(h + pos_embed[0])) + 1) / 2.
// Workgroup (mode, scene of the started batch), one invocation per channel; the batch's agents
// are rows first_row.. of the state buffers (a pooled backend holds several batches). Dispatcher:
// src/gpu/start.rs.

struct StartParams {
    scenes: u32,     // S, scenes in the batch
    modes: u32,      // K
    embed_dim: u32,  // D
    pos_embed: u32,  // offset of pos_embed[0], words
    first_row: u32,  // the batch's first row in state_x and state_h
    pad0: u32,
    pad1: u32,
    pad2: u32,
    fc_encoder: LinearAt,
    gru_input: LinearAt,
    gru_hidden: LinearAt,
    score: MlpAt,
}

@group(0) @binding(0) var<uniform> params: StartParams;
// binding 9: weights4 (common.wgsl)
@group(0) @binding(2) var<storage, read> embed: array<f32>;          // [S, K, D], the batch's
@group(0) @binding(3) var<storage, read_write> state_x: array<f32>;  // [S, K, H]
@group(0) @binding(4) var<storage, read_write> state_h: array<f32>;  // [S, K, H]
@group(0) @binding(5) var<storage, read_write> scores: array<f32>;   // [S, K], the batch's

@compute @workgroup_size(CHANNELS)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let scene = wg.y;
    let row = scene * params.modes + mode;
    let state = (params.first_row + scene) * params.modes + mode;
    let d = params.embed_dim;
    let fc = params.fc_encoder;

    // e0 = W e + b, the embedding staged STAGE values at a time.
    var e0 = weights[fc.b + lid];
    for (var start = 0u; start < d; start = start + STAGE) {
        workgroupBarrier();
        for (var i = lid; i < STAGE; i = i + CHANNELS) {
            if (start + i < d) {
                staged[i / 4u][i % 4u] = embed[row * d + start + i];
            }
        }
        workgroupBarrier();
        let count = min(STAGE, d - start);
        for (var i = 0u; i < count; i = i + 1u) {
            e0 += weights[fc.w + (start + i) * HIDDEN + lid] * staged_at(i);
        }
    }
    let h = gru_step(params.gru_input, params.gru_hidden, e0, 0.0, lid);
    let q = quality(params.score, h, weights[params.pos_embed + lid], lid);
    state_x[state * HIDDEN + lid] = e0;
    state_h[state * HIDDEN + lid] = h;
    if (lid == 0u) {
        scores[row] = q;
    }
}
