// Temporal convolution (kernel K x 1) with stride, dilation, zero padding and groups:
//   y[n, o, t, v] = act(bias[o] + residual[n, o, t, v]
//                       + sum_{c < Cg, k < K} w[o, c, k] * x[n, g*Cg + c, t*stride - pad + k*dilation, v])
// with g = o / (Cout / groups), Cg = Cin / groups, x = 0 outside [0, Tin).
//
// x:        (N, Cin, Tin, V)     f32, row-major
// w:        (Cout, Cin/groups, K) f32
// bias:     (Cout)               f32, read only when HAS_BIAS
// residual: (N, Cout, Tout, V)   f32, read only when HAS_RESIDUAL
// y:        (N, Cout, Tout, V)   f32
//
// Each invocation accumulates 4 output channels x 4 columns ((t, v) positions, WG_X apart).
// When the 4 channels share a group (groups = 1, or Cout/groups a multiple of 4) every input
// load feeds 4 FMAs; otherwise (depthwise) each channel reads its own input. Dispatch:
// (ceil(Tout*V / (4*WG_X)), ceil(Cout / (4*WG_Y)), N).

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
    kernel: u32,
    stride: u32,
    dilation: u32,
    padding: u32,
    groups: u32,
    _pad: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;
// Weights stay f32 in every context (the generated conv kernels say why).
alias Weight = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read> w: array<Weight>;
@group(0) @binding(3) var<storage, read> bias: array<Weight>;
@group(0) @binding(4) var<storage, read> residual: array<Elem>;
@group(0) @binding(5) var<storage, read_write> y: array<Elem>;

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
    let cin_g = params.cin / params.groups;
    let cout_g = params.cout / params.groups;
    let k_len = params.kernel;

    // First input time of each column (may be negative: padding) and its node.
    var tstart: array<i32, 4>;
    var node: array<u32, 4>;
    for (var j = 0u; j < 4u; j++) {
        let col = min(col0 + j * WG_X, cols - 1u);
        let t = col / params.v;
        node[j] = col - t * params.v;
        tstart[j] = i32(t * params.stride) - i32(params.padding);
    }
    var ochan: array<u32, 4>;
    for (var i = 0u; i < 4u; i++) {
        ochan[i] = min(o0 + i, params.cout - 1u);
    }

    let plane = params.t_in * params.v;
    let xsample = n * params.cin * plane;
    let t_in = i32(params.t_in);
    var acc = array<vec4<f32>, 4>(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));

    let g_first = ochan[0] / cout_g;
    if g_first == ochan[3] / cout_g {
        // Shared group: one input vector per (c, k) feeds all four channels.
        for (var c = 0u; c < cin_g; c++) {
            let xplane = xsample + (g_first * cin_g + c) * plane;
            for (var k = 0u; k < k_len; k++) {
                var xv = vec4<f32>(0.0);
                for (var j = 0u; j < 4u; j++) {
                    let ti = tstart[j] + i32(k * params.dilation);
                    if ti >= 0 && ti < t_in {
                        xv[j] = f32(x[xplane + u32(ti) * params.v + node[j]]);
                    }
                }
                for (var i = 0u; i < 4u; i++) {
                    acc[i] = fma(vec4<f32>(f32(w[(ochan[i] * cin_g + c) * k_len + k])), xv, acc[i]);
                }
            }
        }
    } else {
        // The channels straddle groups (depthwise and friends): each reads its own input.
        for (var i = 0u; i < 4u; i++) {
            let g = ochan[i] / cout_g;
            for (var c = 0u; c < cin_g; c++) {
                let xplane = xsample + (g * cin_g + c) * plane;
                for (var k = 0u; k < k_len; k++) {
                    var xv = vec4<f32>(0.0);
                    for (var j = 0u; j < 4u; j++) {
                        let ti = tstart[j] + i32(k * params.dilation);
                        if ti >= 0 && ti < t_in {
                            xv[j] = f32(x[xplane + u32(ti) * params.v + node[j]]);
                        }
                    }
                    acc[i] = fma(vec4<f32>(f32(w[(ochan[i] * cin_g + c) * k_len + k])), xv, acc[i]);
                }
            }
        }
    }

    let ybase = n * params.cout * cols;
    for (var i = 0u; i < 4u; i++) {
        let o = o0 + i;
        if o >= params.cout {
            break;
        }
        var b = 0.0;
        if HAS_BIAS {
            b = f32(bias[o]);
        }
        for (var j = 0u; j < 4u; j++) {
            let col = col0 + j * WG_X;
            if col < cols {
                let idx = ybase + o * cols + col;
                var r = acc[i][j] + b;
                if HAS_RESIDUAL {
                    r += f32(residual[idx]);
                }
                if RELU {
                    r = max(r, 0.0);
                }
                y[idx] = Elem(r);
            }
        }
    }
}
