// The anchor-frame geometry both the anchors kernel and the retrieval/attention kernels compute,
// with the roundings the CPU reference has: the scene and anchor records and the operations whose
// every product and sum is rounded to f32 on its own (`rounded`). Each kernel's params struct has
// a `fence` field that is 0 at run time.
//
// Why: the heading of a near-stationary step is the direction of a millimetre difference of two
// points hundreds of metres from the scene origin, and whether a lane point at the radius is
// retrieved rests on the last bit of a squared distance. A shader compiler may fuse `a * b + c`
// into one FMA or reassociate a sum, which moves that bit; `rounded` forbids it.

struct Scene {
    origin: vec2<f32>,   // agent position, scene frame, metres
    rotation: vec2<f32>, // (cos, sin) of the agent heading
    lanes: vec2<u32>,    // lane points [begin, end)
    boxes: u32,          // its first box record in `lanes` (attend_io.wgsl, the walk)
    pad: u32,
}

struct Anchor {
    position: vec2<f32>,  // scene frame, metres
    heading: vec2<f32>,   // (cos, sin) of the anchor heading
    radius: f32,          // metres
    scene: u32,           // batch index
    iteration: u32,       // the iteration its row runs (0-based)
    pad: u32,
}

// `v` unchanged, behind an integer operation the compiler cannot fold (`params.fence` is 0):
// the f32 operation producing `v` is rounded on its own, never fused into an FMA or
// reassociated with the operation consuming it.
fn rounded(v: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(v) ^ params.fence);
}

// |d| as the reference's `(dx * dx + dy * dy).sqrt()`, squares rounded on their own, so that a
// point at the radius is decided as the reference decides it.
fn distance(d: vec2<f32>) -> f32 {
    return sqrt(rounded(d.x * d.x) + rounded(d.y * d.y));
}

// `v` in the frame of `heading` (cos, sin).
fn rotate_into(v: vec2<f32>, heading: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(heading.x * v.x + heading.y * v.y, -heading.y * v.x + heading.x * v.y);
}
