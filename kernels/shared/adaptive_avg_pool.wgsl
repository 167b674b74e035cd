// Adaptive average pooling over (T, V) with PyTorch's bins: output bin i of o over n inputs
// covers [floor(i*n/o), ceil((i+1)*n/o)), so bins overlap when o does not divide n and an
// output larger than its input repeats inputs.
//   y[n, c, i, j] = mean_{t in bin(i, To, T), v in bin(j, Vo, V)} x[n, c, t, v]
//
// x: (N, C, T, V)   f32
// y: (N, C, To, Vo) f32
//
// One output per invocation, 256 per workgroup; index = gid.x + gid.y * num_workgroups.x * 256.

struct Params {
    len: u32, // N * C * To * Vo
    t_in: u32,
    v_in: u32,
    t_out: u32,
    v_out: u32,
    nearest_t: f32, // the nearest resize's scales (unused here)
    nearest_v: f32,
    _pad0: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read_write> y: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let idx = gid.x + gid.y * groups.x * 256u;
    if idx >= params.len {
        return;
    }
    let j = idx % params.v_out;
    let i = (idx / params.v_out) % params.t_out;
    let plane = idx / (params.v_out * params.t_out);
    let t0 = i * params.t_in / params.t_out;
    let t1 = ((i + 1u) * params.t_in + params.t_out - 1u) / params.t_out;
    let v0 = j * params.v_in / params.v_out;
    let v1 = ((j + 1u) * params.v_in + params.v_out - 1u) / params.v_out;
    let base = plane * params.t_in * params.v_in;
    // One loop over the bin's cells rather than two nested ones: fewer loop iterations
    // against llvmpipe's per-invocation budget (the op checks the bin against it).
    let bv = v1 - v0;
    let cells = (t1 - t0) * bv;
    var acc = 0.0;
    for (var k = 0u; k < cells; k++) {
        acc += f32(x[base + (t0 + k / bv) * params.v_in + v0 + k % bv]);
    }
    y[idx] = Elem(acc / f32(cells));
}
