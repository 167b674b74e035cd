// A K x V convolution that spans all V nodes and collapses them (PGCN's (1 x 26) pyramid and
// head convs, TFGCN's depthwise (3 x 26) classifier conv), zero padded along T:
//   y[n, o, t, 0] = act(bias[o] + sum_{c < Cin/groups, k < K, v < V}
//                       w[o, c, k, v] * x[n, g*Cg + c, t*stride - padding + k, v])
//   with g = o / (Cout / groups), Cg = Cin / groups
//
// x:    (N, Cin, Tin, V)          f32
// w:    (Cout, Cin/groups, K, V)  f32
// bias: (Cout)                    f32, read only when HAS_BIAS
// y:    (N, Cout, Tout, 1)        f32
//
// One output per invocation (a two-level sum), 256 per workgroup; index = gid.x + gid.y * num_workgroups.x * 256.

override HAS_BIAS: bool = true;
override RELU: bool = false;

struct Params {
    len: u32, // N * Cout * Tout
    cin: u32,
    cout: u32,
    t_in: u32,
    t_out: u32,
    v: u32,
    kernel: u32,
    stride: u32,
    padding: u32,
    groups: u32,
    _pad0: u32,
    _pad1: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;
// Weights stay f32 in every context (the generated conv kernels say why).
alias Weight = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read> w: array<Weight>;
@group(0) @binding(3) var<storage, read> bias: array<Weight>;
@group(0) @binding(4) var<storage, read_write> y: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let idx = gid.x + gid.y * groups.x * 256u;
    if idx >= params.len {
        return;
    }
    let t = idx % params.t_out;
    let o = (idx / params.t_out) % params.cout;
    let n = idx / (params.t_out * params.cout);
    let cg = params.cin / params.groups;
    let g = o / (params.cout / params.groups);
    let v = params.v;
    var acc = 0.0;
    for (var c = 0u; c < cg; c++) {
        let xc = (n * params.cin + g * cg + c) * params.t_in;
        let wc = (o * cg + c) * params.kernel;
        for (var k = 0u; k < params.kernel; k++) {
            let src = i32(t * params.stride + k) - i32(params.padding);
            if src < 0 || src >= i32(params.t_in) {
                continue;
            }
            let xr = (xc + u32(src)) * v;
            let wr = (wc + k) * v;
            // Two-level sum: a row of V products, then into the total, so rounding grows with
            // Cin*K + V rather than Cin*K*V terms.
            var row = 0.0;
            for (var j = 0u; j < v; j++) {
                row += f32(w[wr + j]) * f32(x[xr + j]);
            }
            acc += row;
        }
    }
    if HAS_BIAS {
        acc += f32(bias[o]);
    }
    if RELU {
        acc = max(acc, 0.0);
    }
    y[idx] = Elem(acc);
}
