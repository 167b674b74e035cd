// Resize over (T, V) as PyTorch's F.interpolate:
//   BILINEAR: align_corners=True, source = dst * (in - 1) / (out - 1) (0 when out == 1),
//             blended from the 2 x 2 neighbours
//   nearest:  PyTorch's `nearest_idx`: dst when out == in, dst / 2 when out == 2 in, else
//             floor(dst * scale) with scale = f32(in) / f32(out) and the product in f32
//
// x: (N, C, T, V)   f32
// y: (N, C, To, Vo) f32
//
// One output per invocation, 256 per workgroup; index = gid.x + gid.y * num_workgroups.x * 256.

override BILINEAR: bool = true;

struct Params {
    len: u32, // N * C * To * Vo
    t_in: u32,
    v_in: u32,
    t_out: u32,
    v_out: u32,
    nearest_t: f32, // f32(t_in) / f32(t_out), rounded on the host (WGSL's division is not)
    nearest_v: f32, // f32(v_in) / f32(v_out)
    _pad0: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read_write> y: array<Elem>;

// Source index and fraction of output `dst` with align_corners: dst * (in-1) / (out-1) in
// integers, so the fraction carries a single rounding (the float64 reference's value to f32).
fn source(dst: u32, n_in: u32, n_out: u32) -> vec2<f32> {
    if n_out <= 1u {
        return vec2<f32>(0.0, 0.0);
    }
    let q = dst * (n_in - 1u);
    let d = n_out - 1u;
    return vec2<f32>(f32(q / d), f32(q % d) / f32(d));
}

// PyTorch's nearest source index of output `dst` (the scale is its f32 `in / out`).
fn nearest(dst: u32, n_in: u32, n_out: u32, scale: f32) -> u32 {
    if n_out == n_in {
        return dst;
    }
    if n_out == 2u * n_in {
        return dst / 2u;
    }
    return min(u32(floor(f32(dst) * scale)), n_in - 1u);
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let idx = gid.x + gid.y * groups.x * 256u;
    if idx >= params.len {
        return;
    }
    let ov = idx % params.v_out;
    let ot = (idx / params.v_out) % params.t_out;
    let plane = idx / (params.v_out * params.t_out);
    let base = plane * params.t_in * params.v_in;
    if !BILINEAR {
        let st = nearest(ot, params.t_in, params.t_out, params.nearest_t);
        let sv = nearest(ov, params.v_in, params.v_out, params.nearest_v);
        y[idx] = Elem(f32(x[base + st * params.v_in + sv]));
        return;
    }
    let st = source(ot, params.t_in, params.t_out);
    let sv = source(ov, params.v_in, params.v_out);
    let t0 = min(u32(st.x), params.t_in - 1u);
    let v0 = min(u32(sv.x), params.v_in - 1u);
    let t1 = min(t0 + 1u, params.t_in - 1u);
    let v1 = min(v0 + 1u, params.v_in - 1u);
    let ft = st.y;
    let fv = sv.y;
    let r0 = base + t0 * params.v_in;
    let r1 = base + t1 * params.v_in;
    let top = f32(x[r0 + v0]) * (1.0 - fv) + f32(x[r0 + v1]) * fv;
    let bottom = f32(x[r1 + v0]) * (1.0 - fv) + f32(x[r1 + v1]) * fv;
    y[idx] = Elem(top * (1.0 - ft) + bottom * ft);
}
