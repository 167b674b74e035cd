// Pointwise (1x1) convolution with an optional temporal stride: one GEMM per sample,
//   y[n, o, t, v] = act(bias[o] + sum_c w[o, c] * x[n, c, t * t_stride, v] + residual[n, o, t, v])
//
// x:        (N, Cin, Tin, V)   f32, row-major
// w:        (Cout, Cin)        f32
// bias:     (Cout)             f32, read only when HAS_BIAS
// residual: (N, Cout, Tout, V) f32, read only when HAS_RESIDUAL
// y:        (N, Cout, Tout, V) f32
//
// Register-blocked: each invocation accumulates a 4 (output channels) x 4 (columns) block,
// where a column is one (t, v) of the output. The 4 columns of an invocation are WG_X apart,
// so neighbouring invocations read neighbouring addresses. No workgroup memory: on CPU
// adapters barriers cost more than they save. Dispatch: (ceil(Tout*V / (4*WG_X)),
// ceil(Cout / (4*WG_Y)), N).

override WG_X: u32 = 8u;
override WG_Y: u32 = 8u;
override HAS_BIAS: bool = true;
override HAS_RESIDUAL: bool = false;
override RELU: bool = false;

struct Params {
    n: u32,
    cin: u32,
    cout: u32,
    t_in: u32,
    t_out: u32,
    v: u32,
    t_stride: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> residual: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG_X, WG_Y, 1)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let cols = params.t_out * params.v;
    let col0 = wg.x * (4u * WG_X) + lid.x;
    let o0 = (wg.y * WG_Y + lid.y) * 4u;
    let n = wg.z;
    if col0 >= cols || o0 >= params.cout {
        return;
    }

    // Input offset of each column within a channel plane; out-of-range columns and rows are
    // clamped onto valid ones (so loads stay in bounds) and masked at the store. Scalars, not
    // arrays: dynamically indexed private arrays spill to memory on CPU adapters.
    let last = cols - 1u;
    let c0 = col0;
    let c1 = min(col0 + WG_X, last);
    let c2 = min(col0 + 2u * WG_X, last);
    let c3 = min(col0 + 3u * WG_X, last);
    let v = params.v;
    let s = params.t_stride;
    let x0 = (c0 / v) * s * v + c0 % v;
    let x1 = (c1 / v) * s * v + c1 % v;
    let x2 = (c2 / v) * s * v + c2 % v;
    let x3 = (c3 / v) * s * v + c3 % v;
    let w0 = o0 * params.cin;
    let w1 = min(o0 + 1u, params.cout - 1u) * params.cin;
    let w2 = min(o0 + 2u, params.cout - 1u) * params.cin;
    let w3 = min(o0 + 3u, params.cout - 1u) * params.cin;

    let plane = params.t_in * params.v;
    var xb = n * params.cin * plane;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var c = 0u; c < params.cin; c++) {
        let xv = vec4<f32>(x[xb + x0], x[xb + x1], x[xb + x2], x[xb + x3]);
        acc0 = fma(vec4<f32>(w[w0 + c]), xv, acc0);
        acc1 = fma(vec4<f32>(w[w1 + c]), xv, acc1);
        acc2 = fma(vec4<f32>(w[w2 + c]), xv, acc2);
        acc3 = fma(vec4<f32>(w[w3 + c]), xv, acc3);
        xb += plane;
    }

    var acc = array<vec4<f32>, 4>(acc0, acc1, acc2, acc3);
    let ybase = n * params.cout * cols;
    for (var i = 0u; i < 4u; i++) {
        let o = o0 + i;
        if o >= params.cout {
            break;
        }
        var b = 0.0;
        if HAS_BIAS {
            b = bias[o];
        }
        for (var j = 0u; j < 4u; j++) {
            let col = col0 + j * WG_X;
            if col < cols {
                let idx = ybase + o * cols + col;
                var r = acc[i][j] + b;
                if HAS_RESIDUAL {
                    r += residual[idx];
                }
                if RELU {
                    r = max(r, 0.0);
                }
                y[idx] = r;
            }
        }
    }
}
