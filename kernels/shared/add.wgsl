// Elementwise sum of two tensors of the same shape, with an optional ReLU:
//   y[i] = act(a[i] + b[i])
//
// a: (len) f32 (any shape, flattened)
// b: (len) f32
// y: (len) f32
//
// One element per invocation, 256 per workgroup; i = gid.x + gid.y * num_workgroups.x * 256.

override RELU: bool = false;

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
@group(0) @binding(2) var<storage, read> b: array<Elem>;
@group(0) @binding(3) var<storage, read_write> y: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i >= params.len {
        return;
    }
    var r = f32(a[i]) + f32(b[i]);
    if RELU {
        r = max(r, 0.0);
    }
    y[i] = Elem(r);
}
