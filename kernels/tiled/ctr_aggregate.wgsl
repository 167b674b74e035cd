// Tiled family. CTR-GC's per-channel aggregation summed over subsets (TFGCN, MMGCN), with the
// folded BatchNorm shift, the residual and the ReLU of unit_gcn:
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
// Shaped for SIMT GPUs: one workgroup of 32 x 8 invocations owns 32 frames of one (n, c), for
// V <= 32 nodes (the op runs kernels/shared/ctr_aggregate.wgsl for wider graphs). Per subset k it
// stages the channel's whole V x V adjacency (adj + pa, summed once) and its 32 x V input
// frames in workgroup memory (8 KiB), each loaded along its contiguous axis; invocation
// (u, r) then computes node u at frames r, r + 8, r + 16, r + 24, reading its adjacency row
// once per 4 multiply-adds and the frame rows as broadcasts. Lanes u >= V only help load.
// Dispatch: (ceil(T / 32), C, N).

override HAS_RESIDUAL: bool = false;
override RELU: bool = true;

const FRAMES: u32 = 32u;
const ROWS: u32 = 8u;
const THREADS: u32 = 256u;
// V x V and FRAMES x V entries for V <= 32.
const TILE: u32 = 1024u;

struct Params {
    c: u32,
    t: u32,
    v: u32,
    subsets: u32,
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

// a_tile[u * V + v] = adj[n, k*C + c, 0, u*V + v] + pa[k, u, v];
// x_tile[f * V + v] = x3[n, k*C + c, t0 + f, v] (zero past the last frame).
var<workgroup> a_tile: array<f32, TILE>;
var<workgroup> x_tile: array<f32, TILE>;

@compute @workgroup_size(32, 8, 1)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let v = params.v;
    let t = params.t;
    let c = wg.y;
    let n = wg.z;
    let t0 = wg.x * FRAMES;
    let u = lid.x;
    let frames = min(FRAMES, t - t0);
    var acc = vec4<f32>(0.0);
    for (var k = 0u; k < params.subsets; k++) {
        let ch = (n * params.subsets + k) * params.c + c;
        for (var e = li; e < v * v; e += THREADS) {
            a_tile[e] = f32(adj[ch * v * v + e]) + f32(pa[k * v * v + e]);
        }
        let x0 = (ch * t + t0) * v;
        for (var e = li; e < FRAMES * v; e += THREADS) {
            var x = 0.0;
            if e < frames * v {
                x = f32(x3[x0 + e]);
            }
            x_tile[e] = x;
        }
        workgroupBarrier();
        if u < v {
            let arow = u * v;
            let r = lid.y * v;
            for (var s = 0u; s < v; s++) {
                let a = a_tile[arow + s];
                let x = vec4<f32>(
                    x_tile[r + s],
                    x_tile[r + ROWS * v + s],
                    x_tile[r + 2u * ROWS * v + s],
                    x_tile[r + 3u * ROWS * v + s],
                );
                acc = fma(vec4<f32>(a), x, acc);
            }
        }
        workgroupBarrier();
    }
    if u >= v {
        return;
    }
    let out = (n * params.c + c) * t * v;
    let sh = f32(shift[c]);
    for (var j = 0u; j < 4u; j++) {
        let f = lid.y + j * ROWS;
        if f < frames {
            let at = out + (t0 + f) * v + u;
            var r = acc[j] + sh;
            if HAS_RESIDUAL {
                r += f32(residual[at]);
            }
            if RELU {
                r = max(r, 0.0);
            }
            y[at] = Elem(r);
        }
    }
}
