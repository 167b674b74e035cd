// LayerNorm over everything but the batch axis with weight 1 and bias 0 (MMGCN builds it
// inside forward, untrained):
//   y[n, ...] = (x[n, ...] - mean_n) / sqrt(var_n + eps),  var_n biased.
//
// x: (N, L) f32, L = C * T * V per sample
// y: (N, L) f32
//
// One workgroup of 256 per sample: the mean, then the variance about it (two passes, so a
// large mean does not cancel the variance in f32), each a strided sum reduced in workgroup
// memory; then the normalised write. Dispatch: (N, 1, 1).

override EPS: f32 = 1e-5;

struct Params {
    n: u32,
    len: u32, // L
    _pad0: u32,
    _pad1: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read_write> y: array<Elem>;

var<workgroup> partial: array<f32, 256>;

// Sum of `partial` into partial[0]; every invocation must call it.
fn reduce(lid: u32) {
    for (var stride = 128u; stride > 0u; stride /= 2u) {
        workgroupBarrier();
        if lid < stride {
            partial[lid] += partial[lid + stride];
        }
    }
    workgroupBarrier();
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    let base = wg.x * params.len;
    let count = f32(params.len);

    var s = 0.0;
    for (var i = lid; i < params.len; i += 256u) {
        s += f32(x[base + i]);
    }
    partial[lid] = s;
    reduce(lid);
    let mean = partial[0] / count;
    workgroupBarrier();

    var q = 0.0;
    for (var i = lid; i < params.len; i += 256u) {
        let d = f32(x[base + i]) - mean;
        q = fma(d, d, q);
    }
    partial[lid] = q;
    reduce(lid);
    let inv = inverseSqrt(partial[0] / count + EPS);

    for (var i = lid; i < params.len; i += 256u) {
        y[base + i] = Elem((f32(x[base + i]) - mean) * inv);
    }
}
