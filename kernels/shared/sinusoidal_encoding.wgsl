// Sinusoidal encoding of coordinates (MMGCN's PosE): for each input channel c < C and
// frequency k < F,
//   y[n, c*2F + 2k,     t, v] = sin(x[n, c, t, v] * s_k)
//   y[n, c*2F + 2k + 1, t, v] = cos(x[n, c, t, v] * s_k),   s_k = beta / alpha^(k/F)
//
// x:     (N, C, T, V)      f32
// scale: (F, 2)            f32: s_k split as (hi, lo): hi keeps 12 significant bits,
//                          hi + lo = s_k to ~2^-36 relative
// y:     (N, 2*F*C, T, V)  f32
//
// The arguments reach hundreds of radians (beta = 100), where one f32 rounding of the
// product is already ~1e-5. So x is split by masking into a 12-bit head and a tail; the
// head times s_hi is exact (12 x 12 bits), and the three small cross terms carry their own
// tiny rounding. The exact head is reduced modulo 2*pi in three parts (Cody-Waite) before
// sin / cos see it. No fma is relied on: SPIR-V drivers may evaluate it unfused (lavapipe
// does), which silently defeats the usual two-product trick. One (n, c, k, t, v) per invocation, 256 per workgroup;
// i = gid.x + gid.y * num_workgroups.x * 256.

struct Params {
    len: u32,
    c: u32,
    f: u32,
    tv: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<Elem>;
@group(0) @binding(2) var<storage, read> scale: array<Elem>;
@group(0) @binding(3) var<storage, read_write> y: array<Elem>;

const INV_TWO_PI: f32 = 0.15915494309189535;
// 2*pi = TWO_PI_A + TWO_PI_B + TWO_PI_C; A has 8 significant bits, so q * A is exact for
// |q| < 2^16.
const TWO_PI_A: f32 = 6.28125;
const TWO_PI_B: f32 = 0.0019353071693331003;
const TWO_PI_C: f32 = 1.0253131677018246e-11;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i >= params.len {
        return;
    }
    // i enumerates (n, c, k, pos) with pos = t*V + v fastest.
    let pos = i % params.tv;
    let k = (i / params.tv) % params.f;
    let nc = i / (params.tv * params.f);
    let c = nc % params.c;
    let n = nc / params.c;

    let xv = f32(x[nc * params.tv + pos]);
    let s_hi = f32(scale[2u * k]);
    let s_lo = f32(scale[2u * k + 1u]);
    let x_hi = bitcast<f32>(bitcast<u32>(xv) & 0xfffff000u);
    let x_lo = xv - x_hi;
    let p = x_hi * s_hi;
    let e = x_hi * s_lo + x_lo * s_hi + x_lo * s_lo;
    let q = round(p * INV_TWO_PI);
    let r = (((p - q * TWO_PI_A) - q * TWO_PI_B) + e) - q * TWO_PI_C;

    let out_c = params.c * 2u * params.f;
    let ch = c * 2u * params.f + 2u * k;
    let base = (n * out_c + ch) * params.tv + pos;
    y[base] = Elem(sin(r));
    y[base + params.tv] = Elem(cos(r));
}
