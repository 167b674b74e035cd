// CTR-GC's per-channel aggregation summed over subsets (TFGCN), with the folded BatchNorm
// shift, the residual and the ReLU of unit_gcn:
//   y[n, c, t, u] = act(shift[c] + residual[n, c, t, u]
//                       + sum_{k < S, v < V} (adj[n, k*C + c, 0, u*V + v] + pa[k, u, v]) * x3[n, k*C + c, t, v])
//
// x3:       (N, S*C, T, V)   f32 (conv3 of every subset, BatchNorm scale folded in)
// adj:      (N, S*C, 1, V*V) f32 (alpha * conv4(relations), without PA)
// pa:       (S, V, V)        f32
// shift:    (C)              f32
// residual: (N, C, T, V)     f32, read only when HAS_RESIDUAL
// y:        (N, C, T, V)     f32
//
// Each invocation computes 4 frames t0..t0+3 of one (n, c, u), so each adjacency entry is
// loaded once per 4 multiply-adds. 256 per workgroup; index = gid.x + gid.y * num_workgroups.x * 256
// over N * C * ceil(T/4) * V.

override HAS_RESIDUAL: bool = false;
override RELU: bool = true;

struct Params {
    len: u32, // N * C * ceil(T/4) * V
    c: u32,
    t: u32,
    v: u32,
    subsets: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;
// Weights and the relations (adj) stay f32 in every context (the generated conv kernels
// and the CTR-GC model block say why).
alias Weight = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x3: array<Elem>;
@group(0) @binding(2) var<storage, read> adj: array<Weight>;
@group(0) @binding(3) var<storage, read> pa: array<Weight>;
@group(0) @binding(4) var<storage, read> shift: array<Weight>;
@group(0) @binding(5) var<storage, read> residual: array<Elem>;
@group(0) @binding(6) var<storage, read_write> y: array<Elem>;

fn finish(acc: f32, c: u32, at: u32) -> f32 {
    var r = acc + f32(shift[c]);
    if HAS_RESIDUAL {
        r += f32(residual[at]);
    }
    if RELU {
        r = max(r, 0.0);
    }
    return r;
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let idx = gid.x + gid.y * groups.x * 256u;
    if idx >= params.len {
        return;
    }
    let v = params.v;
    let t = params.t;
    let quads = (t + 3u) / 4u;
    let u = idx % v;
    let q = (idx / v) % quads;
    let nc = idx / (v * quads); // n * C + c
    let c = nc % params.c;
    let n = nc / params.c;
    let t0 = q * 4u;
    // Frames past the end are clamped for the loads and skipped at the store.
    let r0 = t0 * v;
    let r1 = min(t0 + 1u, t - 1u) * v;
    let r2 = min(t0 + 2u, t - 1u) * v;
    let r3 = min(t0 + 3u, t - 1u) * v;
    var a0 = 0.0;
    var a1 = 0.0;
    var a2 = 0.0;
    var a3 = 0.0;
    for (var k = 0u; k < params.subsets; k++) {
        let ch = (n * params.subsets + k) * params.c + c;
        let arow = ch * v * v + u * v;
        let prow = (k * v + u) * v;
        let xs = ch * t * v;
        for (var s = 0u; s < v; s++) {
            let a = f32(adj[arow + s]) + f32(pa[prow + s]);
            a0 += a * f32(x3[xs + r0 + s]);
            a1 += a * f32(x3[xs + r1 + s]);
            a2 += a * f32(x3[xs + r2 + s]);
            a3 += a * f32(x3[xs + r3 + s]);
        }
    }
    let out = nc * t * v + u;
    y[out + r0] = Elem(finish(a0, c, out + r0));
    if t0 + 1u < t {
        y[out + r1] = Elem(finish(a1, c, out + r1));
    }
    if t0 + 2u < t {
        y[out + r2] = Elem(finish(a2, c, out + r2));
    }
    if t0 + 3u < t {
        y[out + r3] = Elem(finish(a3, c, out + r3));
    }
}
