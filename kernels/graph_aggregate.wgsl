// PGCN's node aggregation for every subset, stacked along channels (a 1x1 conv over the
// S*C channels then sums the subsets):
//   y[n, i*C + c, t, w] = sum_v x[n, c, t, v] * adj[n, i, v, w]
//
// x:   (N, C, T, V)   f32
// adj: (N, S, V, V)   f32
// y:   (N, S*C, T, V) f32
//
// One (n, c, t, w) per invocation computing all S outputs; 256 per workgroup;
// index = gid.x + gid.y * num_workgroups.x * 256.

struct Params {
    len: u32, // N * C * T * V
    c: u32,
    t: u32,
    v: u32,
    subsets: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> adj: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let idx = gid.x + gid.y * groups.x * 256u;
    if idx >= params.len {
        return;
    }
    let v = params.v;
    let w = idx % v;
    let row = idx / v; // (n * C + c) * T + t
    let plane = params.c * params.t; // rows per sample
    let n = row / plane;
    let within = row % plane; // c * T + t
    let s = params.subsets;
    let x0 = row * v;
    for (var i = 0u; i < s; i++) {
        let a0 = (n * s + i) * v * v + w;
        var acc = 0.0;
        for (var u = 0u; u < v; u++) {
            acc += x[x0 + u] * adj[a0 + u * v];
        }
        y[((n * s + i) * plane + within) * v + w] = acc;
    }
}
