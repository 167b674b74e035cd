// Copies a tensor into a channel slice of a larger one (concatenation along channels is one
// dispatch per input):
//   y[n, offset + c, r] = x[n, c, r]   for c < Cx, r < R (R = product of the trailing dims)
//
// x: (N, Cx, R)   f32
// y: (N, Cy, R)   f32, Cy >= offset + Cx; other channels are left as they are
//
// One element of x per invocation, 256 per workgroup; i = gid.x + gid.y * num_workgroups.x * 256.

struct Params {
    len: u32,
    cx: u32,
    cy: u32,
    rest: u32,
    offset: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i >= params.len {
        return;
    }
    let block = params.cx * params.rest;
    let n = i / block;
    let within = i - n * block;
    y[n * params.cy * params.rest + params.offset * params.rest + within] = x[i];
}
