// Copies a window of channels from one tensor into a window of another (concatenation is one
// dispatch per input; narrowing is one dispatch):
//   y[n, dst_offset + c, r] = x[n, src_offset + c, r]   for c < count, r < R
//
// x: (N, Cx, R) f32 (R = product of the trailing dims), Cx >= src_offset + count
// y: (N, Cy, R) f32, Cy >= dst_offset + count; other channels are left as they are
//
// One copied element per invocation, 256 per workgroup; i = gid.x + gid.y * num_workgroups.x * 256.

struct Params {
    len: u32, // N * count * R
    count: u32,
    cx: u32,
    cy: u32,
    rest: u32,
    src_offset: u32,
    dst_offset: u32,
    _pad: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read_write> y: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i >= params.len {
        return;
    }
    let block = params.count * params.rest;
    let n = i / block;
    let within = i - n * block;
    y[(n * params.cy + params.dst_offset) * params.rest + within] =
        Elem(f32(x[(n * params.cx + params.src_offset) * params.rest + within]));
}
