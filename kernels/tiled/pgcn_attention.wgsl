// Tiled family. PGCN's data-dependent adjacency for every subset i, over the whole sequence:
//   S[n, i, v, w]   = sum_{c < Ce, t < T} a_i[n, c, t, v] * b_i[n, c, t, w] / (Ce * T)
//   out[n, i, v, w] = sigmoid(coef[i] * S[n, i, v, w]) + adj[i, v, w]
//
// proj:    (N, 2*S*Ce, T, V)    f32: a_0 .. a_{S-1} then b_0 .. b_{S-1}, Ce channels each
// coef:    (S)                  f32, the learned 1x1 Conv1d scalar of each subset
// adj:     (S, V, V)            f32, the fixed adjacency plus the learned PA
// out:     (N, S, V, V)         f32, written when the sum is one split (SPLIT false)
// partial: (N, S, splits, V, V) f32 always (raw words, whatever the storage precision): each
//          split's raw sum when SPLIT, for kernels/tiled/pgcn_attention_finish.wgsl
//
// Shaped for SIMT GPUs, for V <= 32 nodes (the op runs kernels/shared/pgcn_attention.wgsl for wider
// graphs): S is a (V x K) . (K x V) product with K = Ce * T, k = c * T + t, and a_i's and b_i's
// rows k are V contiguous values. One workgroup of 32 x 8 invocations owns the whole V x V
// output of one (n, i) over one split of K (`chunk` values, split = workgroup_id.x): per step
// of 32 k it stages a_i's and b_i's 32 x V blocks in workgroup memory (8 KiB), loaded along
// their contiguous axis, and invocation (w, r) accumulates rows r, r + 8, r + 16, r + 24 of
// column w, so every staged value is read by every row or column it meets instead of from
// memory. Lanes w >= V only help load. Splitting K over workgroups gives a long sequence
// N * S * splits workgroups instead of N * S, and keeps each invocation's loops within
// llvmpipe's budget. Dispatch: (splits, S, N).

// Write each split's raw sum to `partial` (a finishing pass applies the rest); otherwise the
// one split's result goes to `out` whole.
override SPLIT: bool = false;

const STEP: u32 = 32u;
const ROWS: u32 = 8u;
const THREADS: u32 = 256u;
// STEP x V entries for V <= 32.
const TILE: u32 = 1024u;

struct Params {
    subsets: u32,
    ce: u32,
    t: u32,
    v: u32,
    chunk: u32, // products a split sums: a multiple of STEP
    splits: u32,
    _pad0: u32,
    _pad1: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> proj: array<Elem>;
@group(0) @binding(2) var<storage, read> coef: array<Elem>;
@group(0) @binding(3) var<storage, read> adj: array<Elem>;
@group(0) @binding(4) var<storage, read_write> out: array<Elem>;
@group(0) @binding(5) var<storage, read_write> partial: array<f32>;

// a_tile[j * V + v] = a_i[n, k0 + j, v], b_tile likewise (zero past the split's end).
var<workgroup> a_tile: array<f32, TILE>;
var<workgroup> b_tile: array<f32, TILE>;

@compute @workgroup_size(32, 8, 1)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let v = params.v;
    let i = wg.y;
    let n = wg.z;
    let s = params.subsets;
    let plane = params.t * v;
    let a0 = (n * 2u * s + i) * params.ce * plane;
    let b0 = (n * 2u * s + s + i) * params.ce * plane;
    let w = lid.x;
    let len = params.ce * params.t;
    let k_lo = wg.x * params.chunk;
    let k_hi = min(len, k_lo + params.chunk);
    var acc = vec4<f32>(0.0);
    for (var k0 = k_lo; k0 < k_hi; k0 += STEP) {
        let filled = min(STEP, k_hi - k0) * v;
        for (var e = li; e < STEP * v; e += THREADS) {
            var a = 0.0;
            var b = 0.0;
            if e < filled {
                a = f32(proj[a0 + k0 * v + e]);
                b = f32(proj[b0 + k0 * v + e]);
            }
            a_tile[e] = a;
            b_tile[e] = b;
        }
        workgroupBarrier();
        if w < v {
            // Rows past V read other staged values (in bounds: j * V + 31 < TILE) and are
            // never stored.
            for (var j = 0u; j < STEP; j++) {
                let row = j * v + lid.y;
                let a = vec4<f32>(
                    a_tile[row],
                    a_tile[row + ROWS],
                    a_tile[row + 2u * ROWS],
                    a_tile[row + 3u * ROWS],
                );
                acc = fma(a, vec4<f32>(b_tile[j * v + w]), acc);
            }
        }
        workgroupBarrier();
    }
    if w >= v {
        return;
    }
    for (var q = 0u; q < 4u; q++) {
        let row = lid.y + q * ROWS;
        if row >= v {
            continue;
        }
        let entry = row * v + w;
        if SPLIT {
            partial[((n * s + i) * params.splits + wg.x) * v * v + entry] = acc[q];
            continue;
        }
        let z = f32(coef[i]) * acc[q] / f32(len);
        // sigmoid in a form that cannot overflow.
        let e = exp(-abs(z));
        let sig = select(e / (1.0 + e), 1.0 / (1.0 + e), z >= 0.0);
        out[(n * s + i) * v * v + entry] = Elem(sig + f32(adj[i * v * v + entry]));
    }
}
