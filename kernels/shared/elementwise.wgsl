// Unary elementwise ops over flat f32 buffers of `len` elements (any shape):
//   y[i] = op(a[i]) for op = OP (0 relu, 1 sigmoid, 2 tanh)
//
// a: (len) f32
// y: (len) f32
//
// 256 invocations per workgroup, one element each; the grid may be 2D when len / 256 exceeds
// the per-dimension workgroup limit: i = gid.x + gid.y * num_workgroups.x * 256.

override OP: u32 = 0u;

struct Params {
    len: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<Elem>;
@group(0) @binding(2) var<storage, read_write> y: array<Elem>;

// tanh(x) = sign(x) (1 - e) / (1 + e), e = exp(-2|x|): never overflows, unlike the
// textbook exp(x) form that some drivers use. Below |x| = 1/8 the subtraction would cancel,
// so a Taylor polynomial takes over (its first omitted term is < 2e-10 relative there).
fn stable_tanh(v: f32) -> f32 {
    let ax = abs(v);
    if ax < 0.125 {
        let x2 = v * v;
        return v * (1.0 + x2 * (-1.0 / 3.0 + x2 * (2.0 / 15.0 + x2 * (-17.0 / 315.0 + x2 * (62.0 / 2835.0)))));
    }
    let e = exp(-2.0 * ax);
    return sign(v) * (1.0 - e) / (1.0 + e);
}

// 1 / (1 + exp(-x)), written so that exp never overflows.
fn stable_sigmoid(v: f32) -> f32 {
    let e = exp(-abs(v));
    if v >= 0.0 {
        return 1.0 / (1.0 + e);
    }
    return e / (1.0 + e);
}

@compute @workgroup_size(256)
fn unary(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i >= params.len {
        return;
    }
    let v = f32(a[i]);
    var r: f32;
    switch OP {
        case 0u: { r = max(v, 0.0); }
        case 1u: { r = stable_sigmoid(v); }
        default: { r = stable_tanh(v); }
    }
    y[i] = Elem(r);
}
