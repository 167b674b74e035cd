"""Writes the register-blocked conv kernels: kernels/blocked/pointwise_conv.wgsl,
kernels/blocked/temporal_conv.wgsl and kernels/blocked/conv3d.wgsl.

Why generated: on CPU adapters (lavapipe) every storage load costs a loop over the SIMD lanes, so
speed follows FMAs per load and wants 16 x 16 blocks (256 accumulators per invocation), and
lavapipe spills dynamically indexed private arrays, so the block must be spelled out in scalars.
Writing that by hand is how mistakes get in. All three kernels share one shape:

- an invocation owns R output channels (rows) x C output positions (columns, WG_X apart, so
  neighbouring invocations read neighbouring addresses);
- the reduction is summed in two levels: a chunk of it into `s*`, then into `a*`, so rounding
  grows with (reduction / chunk + chunk) rather than with the whole reduction;
- the epilogue adds the bias (and the residual), applies the ReLU and stores, masked at the edges.

The Rust side reads the same sizes from src/backend/gpu/blocked_tiles.rs, which this writes too.
Usage: python3 tools/gen_blocked_kernels.py   (writes all three; edit the settings below)
"""
import os
import sys

# (rows, columns, chunk): chunk is input channels per partial sum (pointwise, temporal) or one
# input channel's taps (conv3d).
POINTWISE = (16, 16, 16)
TEMPORAL = (16, 16, 4)
CONV3D = (16, 8, 1)

# Invocations per workgroup along columns (WG_X, every kernel) and rows (WG_Y, per kernel).
WG_X = 8
POINTWISE_WG_Y = 2
TEMPORAL_WG_Y = 2
CONV3D_WG_Y = 4

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
KERNELS = os.path.join(ROOT, "kernels", "blocked")
# The Rust side's copy of these sizes, written from here so that they have one source.
RUST = os.path.join(ROOT, "src", "backend", "gpu")
# An output folder as the first argument (the test that diffs the committed files uses one).
if __name__ == "__main__" and len(sys.argv) > 1:
    KERNELS = RUST = sys.argv[1]


def overrides(wg_y, residual, accumulate=False):
    lines = [
        f"override WG_X: u32 = {WG_X}u;",
        f"override WG_Y: u32 = {wg_y}u;",
        "override HAS_BIAS: bool = true;",
    ]
    if residual:
        lines.append("override HAS_RESIDUAL: bool = false;")
    if accumulate:
        lines.append("// Adds to what y holds (the sum over the input channels of earlier dispatches).")
        lines.append("override ACCUMULATE: bool = false;")
    lines.append("override RELU: bool = false;")
    return "\n".join(lines)


def params(fields):
    body = "\n".join(f"    {f}: u32," for f in fields)
    return f"struct Params {{\n{body}\n}}"


def bindings(residual):
    lines = [
        "// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime",
        "// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.",
        "alias Elem = f32;",
        "// Weights and biases stay f32 in every context: rounding BN-folded weights to f16 costs",
        "// more than every stored activation together.",
        "alias Weight = f32;",
        "",
        "@group(0) @binding(0) var<uniform> params: Params;",
        "@group(0) @binding(1) var<storage, read> x: array<Elem>;",
        "@group(0) @binding(2) var<storage, read> w: array<Weight>;",
        "@group(0) @binding(3) var<storage, read> bias: array<Weight>;",
    ]
    if residual:
        lines.append("@group(0) @binding(4) var<storage, read> residual: array<Elem>;")
        lines.append("@group(0) @binding(5) var<storage, read_write> y: array<Elem>;")
    else:
        lines.append("@group(0) @binding(4) var<storage, read_write> y: array<Elem>;")
    return "\n".join(lines)


def store4(residual, accumulate=False):
    res = (
        "            if HAS_RESIDUAL {\n"
        "                out += f32(residual[row + c]);\n"
        "            }\n"
        if residual
        else ""
    )
    if accumulate:
        res += (
            "            if ACCUMULATE {\n"
            "                out += f32(y[row + c]);\n"
            "            }\n"
        )
    return (
        "// Columns col, col + WG_X, col + 2 WG_X, col + 3 WG_X of one output row, masked at the end.\n"
        "fn store4(row: u32, col: u32, cols: u32, r: vec4<f32>) {\n"
        "    for (var j = 0u; j < 4u; j++) {\n"
        "        let c = col + j * WG_X;\n"
        "        if c < cols {\n"
        "            var out = r[j];\n"
        f"{res}"
        "            if RELU {\n"
        "                out = max(out, 0.0);\n"
        "            }\n"
        "            y[row + c] = Elem(out);\n"
        "        }\n"
        "    }\n"
        "}"
    )


def accumulators(prefix, r, q, indent):
    return [f"{indent}var {prefix}{i}_{k} = vec4<f32>(0.0);" for i in range(r) for k in range(q)]


def fmas(r, c, w_index, indent):
    """Loads of the R weights and the 4-column vectors x_k, then R * C / 4 vec4 FMAs into s."""
    q = c // 4
    out = []
    for k in range(q):
        out.append(f"{indent}let x_{k} = vec4<f32>(" + ", ".join(f"e{4 * k + j}" for j in range(4)) + ");")
    for i in range(r):
        out.append(f"{indent}let k{i} = vec4<f32>(f32(w[w{i} + {w_index}]));")
        for k in range(q):
            out.append(f"{indent}s{i}_{k} = fma(k{i}, x_{k}, s{i}_{k});")
    return out


def merge(r, q, indent):
    return [f"{indent}a{i}_{k} += s{i}_{k};" for i in range(r) for k in range(q)]


def epilogue(r, c, cols_expr):
    q = c // 4
    out = ["    let ybase = n * params.cout * cols;"]
    for i in range(r):
        out.append(f"    if o0 + {i}u < params.cout {{")
        out.append(f"        var b{i} = 0.0;")
        out.append(f"        if HAS_BIAS {{ b{i} = f32(bias[o0 + {i}u]); }}")
        for k in range(q):
            out.append(
                f"        store4(ybase + (o0 + {i}u) * cols, col0 + {4 * k}u * WG_X, {cols_expr}, a{i}_{k} + vec4<f32>(b{i}));"
            )
        out.append("    }")
    out.append("}")
    return out


def main_start(r, c):
    return [
        "@compute @workgroup_size(WG_X, WG_Y, 1)",
        "fn main(",
        "    @builtin(workgroup_id) wg: vec3<u32>,",
        "    @builtin(local_invocation_id) lid: vec3<u32>,",
        ") {",
    ]


def guard(r, c):
    return [
        f"    let col0 = wg.x * ({c}u * WG_X) + lid.x;",
        f"    let o0 = (wg.y * WG_Y + lid.y) * {r}u;",
        "    let n = wg.z;",
        "    if col0 >= cols || o0 >= params.cout {",
        "        return;",
        "    }",
    ]


def write(name, text):
    os.makedirs(KERNELS, exist_ok=True)
    with open(os.path.join(KERNELS, name), "w") as f:
        f.write(text)


def pointwise():
    r, c, chunk = POINTWISE
    q = c // 4
    head = f"""// Pointwise (1x1) convolution with an optional temporal stride: one GEMM per sample,
//   y[n, o, t, v] = act(bias[o] + sum_c w[o, c] * x[n, c, t * t_stride, v] + residual[n, o, t, v])
//
// x:        (N, Cin, Tin, V)   f32, row-major
// w:        (Cout, Cin)        f32
// bias:     (Cout)             f32, read only when HAS_BIAS
// residual: (N, Cout, Tout, V) f32, read only when HAS_RESIDUAL
// y:        (N, Cout, Tout, V) f32
//
// Register-blocked: each invocation accumulates {r} output channels x {c} columns ((t, v)
// positions, WG_X apart): per input channel {r + c} loads feed {r * c} FMAs. Input channels are
// summed in chunks of {chunk} (two-level). Out-of-range rows and columns are clamped for loading
// and masked at the store. No workgroup memory: on CPU adapters barriers cost more than they
// save. Dispatch: (ceil(Tout*V / ({c}*WG_X)), ceil(Cout / ({r}*WG_Y)), N).
// Generated by tools/gen_blocked_kernels.py: edit the generator, not this file.

{overrides(POINTWISE_WG_Y, True)}

{params(["n", "cin", "cout", "t_in", "t_out", "v", "t_stride", "_pad"])}

{bindings(True)}

{store4(True)}

"""
    body = main_start(r, c) + ["    let cols = params.t_out * params.v;"] + guard(r, c)
    body += ["    let last = cols - 1u;", "    let v = params.v;", "    let s = params.t_stride;"]
    for j in range(c):
        body.append(f"    let c{j} = min(col0 + {j}u * WG_X, last);")
        body.append(f"    let x{j} = (c{j} / v) * s * v + c{j} % v;")
    for i in range(r):
        body.append(f"    let w{i} = min(o0 + {i}u, params.cout - 1u) * params.cin;")
    body += ["    let plane = params.t_in * params.v;", "    var xb = n * params.cin * plane;"]
    body += accumulators("a", r, q, "    ")
    body.append(f"    for (var c0 = 0u; c0 < params.cin; c0 += {chunk}u) {{")
    body += accumulators("s", r, q, "        ")
    body.append(f"        for (var c = c0; c < min(c0 + {chunk}u, params.cin); c++) {{")
    for j in range(c):
        body.append(f"            let e{j} = f32(x[xb + x{j}]);")
    body += fmas(r, c, "c", "            ")
    body += ["            xb += plane;", "        }"]
    body += merge(r, q, "        ")
    body.append("    }")
    body += epilogue(r, c, "cols")
    write("pointwise_conv.wgsl", head + "\n".join(body) + "\n")


def temporal():
    r, c, chunk = TEMPORAL
    q = c // 4
    head = f"""// Temporal convolution (kernel K x 1), the register-blocked path for blocks of output
// channels within one group:
//   y[n, o, t, v] = act(bias[o] + residual[n, o, t, v]
//                       + sum_{{c < Cg, k < K}} w[o, c, k] * x[n, g*Cg + c, t*stride - pad + k*dilation, v])
// with g = o / (Cout / groups), Cg = Cin / groups, x = 0 outside [0, Tin).
//
// x:        (N, Cin, Tin, V)     f32, row-major
// w:        (Cout, Cin/groups, K) f32
// bias:     (Cout)               f32, read only when HAS_BIAS
// residual: (N, Cout, Tout, V)   f32, read only when HAS_RESIDUAL
// y:        (N, Cout, Tout, V)   f32
//
// Each invocation accumulates {r} output channels x {c} columns ((t, v) positions, WG_X apart):
// {r + c} loads feed {r * c} FMAs per (c, k). Input channels are summed in chunks of {chunk}
// (two-level). Padding reads a clamped in-range element and selects zero, so the loop has no
// branches. Only for Cout/groups a multiple of {r} (the block then lies in one group);
// temporal_conv.wgsl takes the rest. Dispatch: (ceil(Tout*V / ({c}*WG_X)), ceil(Cout / ({r}*WG_Y)), N).
// Generated by tools/gen_blocked_kernels.py: edit the generator, not this file.

{overrides(TEMPORAL_WG_Y, True)}

{params(["n", "cin", "cout", "t_in", "t_out", "v", "kernel", "stride", "dilation", "padding", "groups", "_pad"])}

{bindings(True)}

{store4(True)}

"""
    body = main_start(r, c) + ["    let cols = params.t_out * params.v;"] + guard(r, c)
    body += [
        "    let cin_g = params.cin / params.groups;",
        "    let k_len = params.kernel;",
        "    let v = params.v;",
        "    let t_in = i32(params.t_in);",
        "    let last = cols - 1u;",
        "    let plane = params.t_in * v;",
        f"    // The block's group: o0 is a multiple of {r} and Cout/groups too, so all rows share it.",
        "    let g = o0 / (params.cout / params.groups);",
        "    let xgroup = n * params.cin * plane + g * cin_g * plane;",
    ]
    for j in range(c):
        body.append(f"    let c{j} = min(col0 + {j}u * WG_X, last);")
        body.append(f"    let nd{j} = c{j} % v;")
        body.append(f"    let ts{j} = i32((c{j} / v) * params.stride) - i32(params.padding);")
    for i in range(r):
        body.append(f"    let w{i} = min(o0 + {i}u, params.cout - 1u) * cin_g * k_len;")
    body += accumulators("a", r, q, "    ")
    body.append(f"    for (var c0 = 0u; c0 < cin_g; c0 += {chunk}u) {{")
    body += accumulators("s", r, q, "        ")
    body.append(f"        for (var c = c0; c < min(c0 + {chunk}u, cin_g); c++) {{")
    body += [
        "            let xplane = xgroup + c * plane;",
        "            let wc = c * k_len;",
        "            for (var k = 0u; k < k_len; k++) {",
        "                let dk = i32(k * params.dilation);",
    ]
    for j in range(c):
        body.append(f"                let t{j} = ts{j} + dk;")
        body.append(
            f"                let e{j} = select(0.0, f32(x[xplane + u32(clamp(t{j}, 0, t_in - 1)) * v + nd{j}]), t{j} >= 0 && t{j} < t_in);"
        )
    body += fmas(r, c, "wc + k", "                ")
    body += ["            }", "        }"]
    body += merge(r, q, "        ")
    body.append("    }")
    body += epilogue(r, c, "cols")
    write("temporal_conv.wgsl", head + "\n".join(body) + "\n")


def conv3d():
    r, c, _ = CONV3D
    q = c // 4
    head = f"""// 3D convolution (PyTorch's Conv3d, no groups, no dilation) as an implicit GEMM:
//   y[n, o, z, i, j] = act(bias[o] + sum_{{c, a, p, q}} w[o, c, a, p, q]
//                                    * x[n, c, z*sd - pd + a, i*sh - ph + p, j*sw - pw + q])
// with x = 0 outside the input.
//
// x:    (N, Cin, D, H, W)        f32, row-major
// w:    (Cout, Cin, KD, KH, KW)  f32 (BatchNorm folded in)
// bias: (Cout)                   f32, read only when HAS_BIAS
// y:    (N, Cout, OD, OH, OW)    f32
//
// Each invocation accumulates {r} output channels x {c} output positions (flattened (z, i, j),
// WG_X apart): per kernel tap {r} weight loads and {c} input loads feed {r * c} FMAs; the
// reduction reads the input in place (no im2col buffer). Each input channel's taps are summed
// apart, then added to the total (two-level). An invocation whose columns share one output
// frame and whose windows lie inside it along H and W takes a path without masks (the frames'
// depth range is then the same for all columns); the others read element 0 for padded taps
// and select zero. Dispatch: (ceil(OD*OH*OW / ({c}*WG_X)), ceil(Cout / ({r}*WG_Y)), N).
//
// One dispatch sums input channels c_lo .. c_hi; the op splits Cin over several dispatches
// (the later ones with ACCUMULATE, the bias in the first, the ReLU in the last) where the
// adapter caps the loop iterations of an invocation: llvmpipe ends every loop once all of
// them have run 65,535 iterations, and its SIMD lanes run both paths' loops when they differ.
// Generated by tools/gen_blocked_kernels.py: edit the generator, not this file.

{overrides(CONV3D_WG_Y, False, accumulate=True)}

{params(["n", "cin", "cout", "d", "h", "w", "od", "oh", "ow", "kd", "kh", "kw", "sd", "sh", "sw", "pd", "ph", "pw", "c_lo", "c_hi"])}

{bindings(False)}

{store4(False, accumulate=True)}

"""
    body = main_start(r, c) + [
        "    let ohw = params.oh * params.ow;",
        "    let cols = params.od * ohw;",
    ] + guard(r, c)
    body += [
        "    let hw = params.h * params.w;",
        "    let plane = params.d * hw;",
        "    let d = i32(params.d);",
        "    let h = i32(params.h);",
        "    let wd = i32(params.w);",
        "    let last = cols - 1u;",
        "    let taps = params.kd * params.kh * params.kw;",
    ]
    for j in range(c):
        body.append(f"    let p{j} = min(col0 + {j}u * WG_X, last);")
        body.append(f"    let z{j} = i32((p{j} / ohw) * params.sd) - i32(params.pd);")
        body.append(f"    let i{j} = i32(((p{j} / params.ow) % params.oh) * params.sh) - i32(params.ph);")
        body.append(f"    let j{j} = i32((p{j} % params.ow) * params.sw) - i32(params.pw);")
    for i in range(r):
        body.append(f"    let w{i} = min(o0 + {i}u, params.cout - 1u) * params.cin * taps;")
    body += accumulators("a", r, q, "    ")
    # The fast path: every column in one output frame (so the kd taps in range are the same
    # for all) and every window inside the frame along H and W: no masks, plain loads.
    inside = " && ".join(
        f"i{j} >= 0 && i{j} + kh <= h && j{j} >= 0 && j{j} + kw <= wd" for j in range(c)
    )
    body += [
        "    let kh = i32(params.kh);",
        "    let kw = i32(params.kw);",
        f"    let one_frame = p0 / ohw == p{c - 1} / ohw;",
        f"    let inside = one_frame && {inside};",
        "    if inside {",
        "        let a_lo = u32(max(0, -z0));",
        "        let a_hi = u32(clamp(d - z0, 0, i32(params.kd)));",
    ]
    for j in range(c):
        body.append(f"        let b{j} = u32(i{j} * wd + j{j});")
    body.append("        for (var c = params.c_lo; c < params.c_hi; c++) {")
    body.append("            let xc = (n * params.cin + c) * plane;")
    body += accumulators("s", r, q, "            ")
    body.append("            for (var a = a_lo; a < a_hi; a++) {")
    body.append("                let xa = xc + u32(z0 + i32(a)) * hw;")
    body.append("                let ta = (c * params.kd + a) * params.kh;")
    body.append("                for (var p = 0u; p < params.kh; p++) {")
    body.append("                    let xp = xa + p * params.w;")
    body.append("                    let tp = (ta + p) * params.kw;")
    body.append("                    for (var q = 0u; q < params.kw; q++) {")
    for j in range(c):
        body.append(f"                        let e{j} = f32(x[xp + b{j} + q]);")
    body += fmas(r, c, "tp + q", "                        ")
    body += ["                    }", "                }", "            }"]
    body += merge(r, q, "            ")
    body += ["        }", "    } else {"]
    body += ["    var tap = params.c_lo * taps;", "    for (var c = params.c_lo; c < params.c_hi; c++) {"]
    body.append("        let xc = i32((n * params.cin + c) * plane);")
    body += accumulators("s", r, q, "        ")
    body.append("        for (var a = 0u; a < params.kd; a++) {")
    for j in range(c):
        body.append(f"            let zz{j} = z{j} + i32(a);")
        body.append(f"            let vz{j} = zz{j} >= 0 && zz{j} < d;")
    body.append("            for (var p = 0u; p < params.kh; p++) {")
    for j in range(c):
        body.append(f"                let ii{j} = i{j} + i32(p);")
        body.append(f"                let vi{j} = vz{j} && ii{j} >= 0 && ii{j} < h;")
        body.append(f"                let row{j} = xc + (zz{j} * h + ii{j}) * wd;")
    body.append("                for (var q = 0u; q < params.kw; q++) {")
    for j in range(c):
        body.append(f"                    let jj{j} = j{j} + i32(q);")
        body.append(f"                    let ok{j} = vi{j} && jj{j} >= 0 && jj{j} < wd;")
        body.append(f"                    let e{j} = select(0.0, f32(x[select(0u, u32(row{j} + jj{j}), ok{j})]), ok{j});")
    body += fmas(r, c, "tap", "                    ")
    body += ["                    tap += 1u;", "                }", "            }", "        }"]
    body += merge(r, q, "        ")
    body.append("    }")
    body.append("    }")
    body += epilogue(r, c, "cols")
    write("conv3d.wgsl", head + "\n".join(body) + "\n")


def rust_tiles():
    """src/backend/gpu/blocked_tiles.rs: the sizes above as Rust constants."""
    def block(name, t, chunk=True):
        text = f"pub(super) const {name}_BLOCK: (u32, u32) = ({t[0]}, {t[1]});\n"
        return text + (f"pub(super) const {name}_CHUNK: u64 = {t[2]};\n" if chunk else "")
    text = f"""// Generated by tools/gen_blocked_kernels.py: the blocked family's conv tiles, as that
// generator writes them into kernels/blocked/ (edit the generator, not this file).
// BLOCK: (output channels, columns) per invocation; CHUNK: input channels per partial sum;
// WG: invocations per workgroup (columns, rows).

pub(super) const POINTWISE_WG: (u32, u32) = ({WG_X}, {POINTWISE_WG_Y});
{block("POINTWISE", POINTWISE)}pub(super) const TEMPORAL_WG: (u32, u32) = ({WG_X}, {TEMPORAL_WG_Y});
{block("TEMPORAL", TEMPORAL)}pub(super) const CONV3D_WG: (u32, u32) = ({WG_X}, {CONV3D_WG_Y});
{block("CONV3D", CONV3D, chunk=False)}"""
    os.makedirs(RUST, exist_ok=True)
    with open(os.path.join(RUST, "blocked_tiles.rs"), "w") as f:
        f.write(text)


if __name__ == "__main__":
    pointwise()
    temporal()
    conv3d()
    rust_tiles()
