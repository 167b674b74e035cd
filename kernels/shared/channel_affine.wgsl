// Per-channel (optionally per-channel-and-node) eval-mode BatchNorm, for the normalisations
// of raw inputs (`data_bn`, the frames' BatchNorm3d; BatchNorm after a conv is folded into the
// conv instead):
//   y[n, c, t, v] = act((x[n, c, t, v] - centre[p]) * scale[p] + shift[p]),
//   p = c * c_stride + v * v_stride
// (centre, scale, shift of shape (C): c_stride 1, v_stride 0; of shape (C, V): c_stride V,
// v_stride 1). The centre is subtracted before the scale, as PyTorch does: coordinates far
// from zero (pixels near 320, millimetres near 900) cancel against their mean exactly there,
// where x * scale + (shift - centre * scale) would round at the large magnitude first.
//
// x:      (N, C, T, V) f32
// centre: (C) or (C, V) f32
// scale:  same shape as centre
// shift:  same shape as centre
// y:      (N, C, T, V) f32
//
// One element per invocation, 256 per workgroup; i = gid.x + gid.y * num_workgroups.x * 256.

override RELU: bool = false;

struct Params {
    len: u32,
    c: u32,
    t: u32,
    v: u32,
    c_stride: u32,
    v_stride: u32,
    _pad0: u32,
    _pad1: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read> centre: array<Elem>;
@group(0) @binding(3) var<storage, read> scale: array<Elem>;
@group(0) @binding(4) var<storage, read> shift: array<Elem>;
@group(0) @binding(5) var<storage, read_write> y: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i >= params.len {
        return;
    }
    let v = i % params.v;
    let c = (i / (params.v * params.t)) % params.c;
    let p = c * params.c_stride + v * params.v_stride;
    var r = fma(f32(x[i]) - f32(centre[p]), f32(scale[p]), f32(shift[p]));
    if RELU {
        r = max(r, 0.0);
    }
    y[i] = Elem(r);
}
