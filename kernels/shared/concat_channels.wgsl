// Concatenation along axis 1 of up to 6 inputs in one dispatch (a longer list takes one
// dispatch per 6, each writing its window of y), with the residual add and ReLU that follow
// it in the multi-scale temporal block:
//   y[n, o, r] = act(x_p[n, c, r] + residual[n, o, r]),  o = dst_offset + ends[p-1] + c,
//   for c < ends[p] - ends[p-1], r < R (ends[-1] = 0; ends[5] is the window's channel count).
//
// x0: (N, C_0, R) f32 (R = product of the trailing dims)
// x1: (N, C_1, R) f32
// x2: (N, C_2, R) f32
// x3: (N, C_3, R) f32
// x4: (N, C_4, R) f32
// x5: (N, C_5, R) f32
//     (an x_p past the last input is a placeholder buffer, never read: its ends entries
//     equal the total)
// residual: (N, Cy, R) f32, read only when HAS_RESIDUAL
// y:  (N, Cy, R) f32, Cy >= dst_offset + ends[5]; other channels are left as they are
//
// One output element per invocation, 256 per workgroup, i = gid.x + gid.y * num_workgroups.x * 256
// over N * ends[5] * R; the element's input is picked by its channel (the storage
// bindings of WGSL cannot be indexed, hence the switch).

override HAS_RESIDUAL: bool = false;
override RELU: bool = false;

struct Params {
    len: u32, // N * ends[5] * R
    rest: u32,
    cy: u32,
    dst_offset: u32,
    // Cumulative channel counts: input p holds channels ends[p-1] .. ends[p] of this window.
    ends: array<vec4<u32>, 2>,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x0: array<Elem>;
@group(0) @binding(2) var<storage, read> x1: array<Elem>;
@group(0) @binding(3) var<storage, read> x2: array<Elem>;
@group(0) @binding(4) var<storage, read> x3: array<Elem>;
@group(0) @binding(5) var<storage, read> x4: array<Elem>;
@group(0) @binding(6) var<storage, read> x5: array<Elem>;
@group(0) @binding(7) var<storage, read> residual: array<Elem>;
@group(0) @binding(8) var<storage, read_write> y: array<Elem>;

fn end(p: u32) -> u32 {
    return params.ends[p / 4u][p % 4u];
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i >= params.len {
        return;
    }
    let r = i % params.rest;
    let nc = i / params.rest;
    let total = end(5u);
    let c = nc % total;
    let n = nc / total;
    var p = 0u;
    for (var q = 0u; q < 5u; q++) {
        if c >= end(q) {
            p = q + 1u;
        }
    }
    var lo = 0u;
    if p > 0u {
        lo = end(p - 1u);
    }
    let at = (n * (end(p) - lo) + c - lo) * params.rest + r;
    var v = 0.0;
    switch p {
        case 0u: { v = f32(x0[at]); }
        case 1u: { v = f32(x1[at]); }
        case 2u: { v = f32(x2[at]); }
        case 3u: { v = f32(x3[at]); }
        case 4u: { v = f32(x4[at]); }
        default: { v = f32(x5[at]); }
    }
    let out = (n * params.cy + params.dst_offset + c) * params.rest + r;
    if HAS_RESIDUAL {
        v += f32(residual[out]);
    }
    if RELU {
        v = max(v, 0.0);
    }
    y[out] = Elem(v);
}
