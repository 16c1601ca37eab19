// Anchors and radii (docs/model.md iteration steps 1-3) for every (active scene, mode, segment), in
// f32 as the reference forms them: path length from the origin, radius clamp(factor * L, r_lo,
// r_hi), anchor = scene-frame point at step (s+1) T/N - 1, heading from the step reaching it
// (kept as cos/sin), the factor decay * 0.5^i of each row's own iteration i (its active-list
// entry). One invocation per (active scene, mode). Dispatcher: src/gpu/anchors.rs.
//
// Every product and sum of the frame transform and of the path length is rounded to f32 on its
// own, in the order the reference writes it (geometry.wgsl: `rounded`, `distance`).

override ELEMENTS: u32 = 64u;  // invocations per workgroup, set from Rust

struct AnchorsParams {
    active_count: u32,          // scenes in this iteration's active list
    modes: u32,              // K
    steps: u32,              // T
    segments: u32,           // N
    steps_per_segment: u32,  // T / N
    r_lo: f32,               // metres
    r_hi: f32,               // metres
    fence: u32,              // 0 at run time, unknown to the compiler: see `rounded`
}

@group(0) @binding(0) var<uniform> params: AnchorsParams;
@group(0) @binding(1) var<storage, read> active_scenes: array<ActiveRow>;  // [A]
@group(0) @binding(2) var<storage, read> traj: array<f32>;         // [S, K, T, 2] agent frame
@group(0) @binding(3) var<storage, read> scenes: array<Scene>;     // [S]
@group(0) @binding(4) var<storage, read_write> anchors: array<Anchor>;  // [A, N, K]

// R(phi) p + o, each operation rounded to f32 as the reference evaluates
// `p.x c - p.y s + o.x`, `p.x s + p.y c + o.y`.
fn to_scene(p: vec2<f32>, s: Scene) -> vec2<f32> {
    let c = s.rotation.x;
    let sn = s.rotation.y;
    let x = rounded(rounded(p.x * c) - rounded(p.y * sn)) + s.origin.x;
    let y = rounded(rounded(p.x * sn) + rounded(p.y * c)) + s.origin.y;
    return vec2<f32>(x, y);
}

@compute @workgroup_size(ELEMENTS)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let unit = gid.x;
    if (unit >= params.active_count * params.modes) {
        return;
    }
    let slot = unit / params.modes;
    let mode = unit % params.modes;
    let entry = active_scenes[slot];
    let scene_index = entry.row;
    let scene = scenes[scene_index];
    let base = (scene_index * params.modes + mode) * params.steps * 2u;

    var previous = vec2<f32>(0.0, 0.0);
    var length = 0.0;
    for (var t = 0u; t < params.steps; t = t + 1u) {
        let p = vec2<f32>(traj[base + 2u * t], traj[base + 2u * t + 1u]);
        let d = p - previous;
        length += distance(d);
        previous = p;
    }
    var radius = length * entry.radius_factor;
    if (radius < params.r_lo) {
        radius = params.r_lo;
    } else if (radius > params.r_hi) {
        radius = params.r_hi;
    }

    for (var s = 0u; s < params.segments; s = s + 1u) {
        let e = (s + 1u) * params.steps_per_segment - 1u;
        let here = to_scene(vec2<f32>(traj[base + 2u * e], traj[base + 2u * e + 1u]), scene);
        let before = to_scene(vec2<f32>(traj[base + 2u * e - 2u], traj[base + 2u * e - 1u]), scene);
        let d = here - before;
        let len = distance(d);
        var heading = vec2<f32>(1.0, 0.0);
        if (len > 0.0) {
            heading = d / len;
        }
        var a: Anchor;
        a.position = here;
        a.heading = heading;
        a.radius = radius;
        a.scene = scene_index;
        a.iteration = entry.iteration;
        anchors[(slot * params.segments + s) * params.modes + mode] = a;
    }
}
