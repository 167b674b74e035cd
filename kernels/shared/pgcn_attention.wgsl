// PGCN's data-dependent adjacency for every subset i, over the whole sequence:
//   S[n, i, v, w]   = sum_{c < Ce, t < T} a_i[n, c, t, v] * b_i[n, c, t, w] / (Ce * T)
//   out[n, i, v, w] = sigmoid(coef[i] * S[n, i, v, w]) + adj[i, v, w]
//
// proj: (N, 2*S*Ce, T, V) f32: a_0 .. a_{S-1} then b_0 .. b_{S-1}, Ce channels each
// coef: (S)               f32, the learned 1x1 Conv1d scalar of each subset
// adj:  (S, V, V)         f32, the fixed adjacency plus the learned PA
// out:  (N, S, V, V)      f32
//
// One (v, w) per invocation; the reduction over Ce*T runs in the invocation, in f32, over
// k_lo .. k_hi of it. Where the adapter caps an invocation's loop iterations (llvmpipe: 65,535
// for all loops together), the op splits the reduction over several dispatches: the later
// ones ACCUMULATE onto the raw sum that out holds, and only the last one (FINISH) applies the
// scale, sigmoid and adjacency. Dispatch: (ceil(V*V / 64), S, N).

override ACCUMULATE: bool = false;
override FINISH: bool = true;

struct Params {
    subsets: u32,
    ce: u32,
    t: u32,
    v: u32,
    k_lo: u32,
    k_hi: u32,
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

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let v = params.v;
    let vw = gid.x;
    if vw >= v * v {
        return;
    }
    let i = gid.y;
    let n = gid.z;
    let row = vw / v;
    let col = vw % v;
    let s = params.subsets;
    let plane = params.t * v;
    // Channel c of a_i and of b_i within sample n.
    let a0 = (n * 2u * s + i) * params.ce * plane + row;
    let b0 = (n * 2u * s + s + i) * params.ce * plane + col;
    let len = params.ce * params.t;
    let o = ((n * s + i) * v + row) * v + col;
    var acc = 0.0;
    for (var k = params.k_lo; k < params.k_hi; k++) {
        acc += f32(proj[a0 + k * v]) * f32(proj[b0 + k * v]);
    }
    if ACCUMULATE {
        acc += f32(out[o]);
    }
    if !FINISH {
        out[o] = Elem(acc);
        return;
    }
    let z = f32(coef[i]) * acc / f32(len);
    // sigmoid in a form that cannot overflow.
    let e = exp(-abs(z));
    let sig = select(e / (1.0 + e), 1.0 / (1.0 + e), z >= 0.0);
    out[o] = Elem(sig + f32(adj[(i * v + row) * v + col]));
}
