// GPU family. Pointwise (1x1) convolution with an optional temporal stride, as one tiled GEMM
// per sample:
//   y[n, o, t, v] = act(bias[o] + sum_c w[o, c] * x[n, c, t * t_stride, v] + residual[n, o, t, v])
//
// x:        (N, Cin, Tin, V)   f32, row-major
// w:        (Cout, Cin)        f32
// bias:     (Cout)             f32, read only when HAS_BIAS
// residual: (N, Cout, Tout, V) f32, read only when HAS_RESIDUAL
// y:        (N, Cout, Tout, V) f32
//
// Shaped for SIMT GPUs: a workgroup of 16 x 16 invocations owns a 64 (output channels) x 64
// (columns, i.e. (t, v) positions) tile of y, each invocation 4 x 4 of it (16 accumulators):
// rows ty + 16 i and columns tx + 16 j, so neighbouring invocations read and write
// neighbouring columns. Per step of 16 input channels the workgroup stages w's 64 x 16 block
// and x's 16 x 64 block in workgroup memory (8 KiB), each loaded along its contiguous axis,
// then every invocation reads 4 + 4 values of it per 16 FMAs. Out-of-range rows, columns and
// channels load as zero and are masked at the store.
// Dispatch: (ceil(Tout*V / 64), ceil(Cout / 64), N).

override HAS_BIAS: bool = true;
override HAS_RESIDUAL: bool = false;
override RELU: bool = false;

const TILE: u32 = 64u;
const STEP: u32 = 16u;
const THREADS: u32 = 256u;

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

// w_tile[k * TILE + m] = w[row0 + m, k0 + k]; x_tile[k * TILE + j] = x's channel k0 + k at
// column col0 + j.
var<workgroup> w_tile: array<f32, 1024>;
var<workgroup> x_tile: array<f32, 1024>;

// Where output column `col` ((t, v) of Tout x V) reads in an input channel's (Tin, V) plane.
fn source_column(col: u32) -> u32 {
    if params.t_stride == 1u {
        return col;
    }
    return (col / params.v) * params.t_stride * params.v + col % params.v;
}

@compute @workgroup_size(16, 16, 1)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let cin = params.cin;
    let cout = params.cout;
    let cols = params.t_out * params.v;
    let plane = params.t_in * params.v;
    let n = wg.z;
    let col0 = wg.x * TILE;
    let row0 = wg.y * TILE;
    let x_base = n * cin * plane;

    var acc: array<vec4<f32>, 4>;
    for (var k0 = 0u; k0 < cin; k0 += STEP) {
        // 1024 values of each block, 4 per invocation; consecutive invocations take
        // consecutive input channels of a w row, consecutive columns of an x row.
        for (var q = 0u; q < 4u; q++) {
            let e = li + q * THREADS;
            let m = e / STEP;
            let k = e % STEP;
            var a = 0.0;
            if row0 + m < cout && k0 + k < cin {
                a = w[(row0 + m) * cin + k0 + k];
            }
            w_tile[k * TILE + m] = a;
            let kb = e / TILE;
            let j = e % TILE;
            var b = 0.0;
            if k0 + kb < cin && col0 + j < cols {
                b = x[x_base + (k0 + kb) * plane + source_column(col0 + j)];
            }
            x_tile[kb * TILE + j] = b;
        }
        workgroupBarrier();
        for (var k = 0u; k < STEP; k++) {
            let a = vec4<f32>(
                w_tile[k * TILE + lid.y],
                w_tile[k * TILE + lid.y + 16u],
                w_tile[k * TILE + lid.y + 32u],
                w_tile[k * TILE + lid.y + 48u],
            );
            let b = vec4<f32>(
                x_tile[k * TILE + lid.x],
                x_tile[k * TILE + lid.x + 16u],
                x_tile[k * TILE + lid.x + 32u],
                x_tile[k * TILE + lid.x + 48u],
            );
            acc[0] += a[0] * b;
            acc[1] += a[1] * b;
            acc[2] += a[2] * b;
            acc[3] += a[3] * b;
        }
        workgroupBarrier();
    }

    let out_base = n * cout * cols;
    for (var i = 0u; i < 4u; i++) {
        let row = row0 + lid.y + i * 16u;
        if row >= cout {
            continue;
        }
        var b = 0.0;
        if HAS_BIAS {
            b = bias[row];
        }
        for (var j = 0u; j < 4u; j++) {
            let col = col0 + lid.x + j * 16u;
            if col < cols {
                let at = out_base + row * cols + col;
                var out = acc[i][j] + b;
                if HAS_RESIDUAL {
                    out += residual[at];
                }
                if RELU {
                    out = max(out, 0.0);
                }
                y[at] = out;
            }
        }
    }
}
