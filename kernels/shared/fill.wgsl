// Fills a buffer with one 32-bit word (tests poison outputs with NaN before a kernel writes
// them: one f32 NaN a word, or two f16 NaNs in an f16 context). Words, not elements, so that
// one kernel serves both storage precisions.
// params: { len: u32 (words), value_bits: u32 }
// y: (len) u32

struct Params {
    len: u32,
    value_bits: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> y: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i < params.len {
        y[i] = params.value_bits;
    }
}
