// K x 1 max pooling along T with stride and padding (padded frames never win), followed by an
// optional per-channel affine (the BatchNorm after TFGCN's max-pool branch):
//   y[n, c, o, v] = max_{k < K, 0 <= o*stride - padding + k < T} x[n, c, o*stride - padding + k, v]
//   y = y * scale[c] + shift[c]   when HAS_AFFINE
//
// x:     (N, C, T, V)    f32
// scale: (C)             f32, read only when HAS_AFFINE
// shift: (C)             f32, read only when HAS_AFFINE
// y:     (N, C, Tout, V) f32, Tout = (T + 2*padding - K) / stride + 1
//
// One output per invocation, 256 per workgroup; index = gid.x + gid.y * num_workgroups.x * 256.

override HAS_AFFINE: bool = false;

struct Params {
    len: u32, // N * C * Tout * V
    c: u32,
    t_in: u32,
    t_out: u32,
    v: u32,
    kernel: u32,
    stride: u32,
    padding: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;
// The BatchNorm's scale and shift stay f32 in every context, as every weight.
alias Weight = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read> scale: array<Weight>;
@group(0) @binding(3) var<storage, read> shift: array<Weight>;
@group(0) @binding(4) var<storage, read_write> y: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let idx = gid.x + gid.y * groups.x * 256u;
    if idx >= params.len {
        return;
    }
    let v = params.v;
    let col = idx % v;
    let o = (idx / v) % params.t_out;
    let plane = idx / (v * params.t_out); // n * C + c
    var best = -3.40282347e38;
    for (var k = 0u; k < params.kernel; k++) {
        // Signed arithmetic: the first window starts before frame 0.
        let src = i32(o * params.stride + k) - i32(params.padding);
        if src >= 0 && src < i32(params.t_in) {
            best = max(best, f32(x[(plane * params.t_in + u32(src)) * v + col]));
        }
    }
    if HAS_AFFINE {
        let c = plane % params.c;
        best = best * f32(scale[c]) + f32(shift[c]);
    }
    y[idx] = Elem(best);
}
