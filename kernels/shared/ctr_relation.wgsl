// CTR-GC's channel-wise node relations (TFGCN), from the time means of two 1x1 projections:
//   m[n, k*R + r, 0, u*V + v] = tanh(proj[n, k*R + r, 0, u] - proj[n, S*R + k*R + r, 0, v])
//
// proj: (N, 2*S*R, 1, V) f32: conv1 of subsets 0..S-1, then conv2 of subsets 0..S-1
// m:    (N, S*R, 1, V*V) f32
//
// One element of m per invocation, 256 per workgroup; index = gid.x + gid.y * num_workgroups.x * 256.

struct Params {
    len: u32, // N * S*R * V * V
    half: u32, // S * R
    v: u32,
    _pad: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> proj: array<Elem>;
@group(0) @binding(2) var<storage, read_write> m: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let idx = gid.x + gid.y * groups.x * 256u;
    if idx >= params.len {
        return;
    }
    let v = params.v;
    let col = idx % v;
    let u = (idx / v) % v;
    let ch = idx / (v * v); // n * half + k*R + r
    let n = ch / params.half;
    let within = ch % params.half;
    let d = f32(proj[(n * 2u * params.half + within) * v + u])
        - f32(proj[(n * 2u * params.half + params.half + within) * v + col]);
    // tanh through exp(-2|d|): no overflow for any d.
    let e = exp(-2.0 * abs(d));
    m[idx] = Elem(sign(d) * (1.0 - e) / (1.0 + e));
}
