// Tiled family. The finishing pass of kernels/tiled/pgcn_attention.wgsl when its sum over
// K = Ce * T ran in several splits:
//   out[n, i, v, w] = sigmoid(coef[i] * sum_g partial[n, i, g, v, w] / (Ce * T)) + adj[i, v, w]
//
// partial: (N, S, splits, V, V) f32 (raw words, whatever the storage precision)
// coef:    (S)                  f32
// adj:     (S, V, V)            f32
// out:     (N, S, V, V)         f32
//
// One output entry per invocation, 256 per workgroup, over N * S * V * V; the splits are
// summed in order, so the result does not depend on how the first pass was scheduled.

struct Params {
    len: u32, // N * S * V * V
    subsets: u32,
    vv: u32, // V * V
    splits: u32,
    products: u32, // Ce * T
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> partial: array<f32>;
@group(0) @binding(2) var<storage, read> coef: array<Elem>;
@group(0) @binding(3) var<storage, read> adj: array<Elem>;
@group(0) @binding(4) var<storage, read_write> out: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let o = gid.x + gid.y * groups.x * 256u;
    if o >= params.len {
        return;
    }
    let entry = o % params.vv;
    let ni = o / params.vv; // n * S + i
    let i = ni % params.subsets;
    var sum = 0.0;
    for (var g = 0u; g < params.splits; g++) {
        sum += partial[(ni * params.splits + g) * params.vv + entry];
    }
    let z = f32(coef[i]) * sum / f32(params.products);
    // sigmoid in a form that cannot overflow.
    let e = exp(-abs(z));
    let sig = select(e / (1.0 + e), 1.0 / (1.0 + e), z >= 0.0);
    out[o] = Elem(sig + f32(adj[i * params.vv + entry]));
}
