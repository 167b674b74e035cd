// Max pooling over (D, H, W) with stride and padding (PyTorch's MaxPool3d, floor mode);
// padded cells never win.
//
// x: (N*C planes, D, H, W)    f32
// y: (N*C planes, OD, OH, OW) f32
//
// One output per invocation, 256 per workgroup; index = gid.x + gid.y * num_workgroups.x * 256.

struct Params {
    len: u32, // N * C * OD * OH * OW
    d: u32,
    h: u32,
    w: u32,
    od: u32,
    oh: u32,
    ow: u32,
    kd: u32,
    kh: u32,
    kw: u32,
    sd: u32,
    sh: u32,
    sw: u32,
    pd: u32,
    ph: u32,
    pw: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read_write> y: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let idx = gid.x + gid.y * groups.x * 256u;
    if idx >= params.len {
        return;
    }
    let j = idx % params.ow;
    let i = (idx / params.ow) % params.oh;
    let z = (idx / (params.ow * params.oh)) % params.od;
    let plane = idx / (params.ow * params.oh * params.od);
    let z0 = i32(z * params.sd) - i32(params.pd);
    let i0 = i32(i * params.sh) - i32(params.ph);
    let j0 = i32(j * params.sw) - i32(params.pw);
    let base = plane * params.d * params.h * params.w;
    // -inf: padding never wins, and every window holds at least one cell (padding <= k/2).
    var best = bitcast<f32>(0xff800000u);
    for (var a = 0u; a < params.kd; a++) {
        let zz = z0 + i32(a);
        if zz < 0 || zz >= i32(params.d) {
            continue;
        }
        for (var p = 0u; p < params.kh; p++) {
            let ii = i0 + i32(p);
            if ii < 0 || ii >= i32(params.h) {
                continue;
            }
            let row = base + (u32(zz) * params.h + u32(ii)) * params.w;
            for (var q = 0u; q < params.kw; q++) {
                let jj = j0 + i32(q);
                if jj >= 0 && jj < i32(params.w) {
                    best = max(best, f32(x[row + u32(jj)]));
                }
            }
        }
    }
    y[idx] = Elem(best);
}
