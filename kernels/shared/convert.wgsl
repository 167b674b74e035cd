// Converts a tensor between f32 and the context's storage precision (f16 contexts keep the
// coordinates f32 up to the sinusoidal encoding, then convert), one element per invocation:
//   TO_F32 = false:  wide[i] -> narrow[i]   (f32 to storage)
//   TO_F32 = true:   narrow[i] -> wide[i]   (storage to f32)
//
// wide:   (len) f32, always (any shape, flattened)
// narrow: (len) Elem: f16 in an f16 context (f32 in an f32 one, where no conversion runs)
//
// Both are bound read_write so that one kernel serves both directions; the override picks
// which one is read. i = gid.x + gid.y * num_workgroups.x * 256, 256 per workgroup.

override TO_F32: bool = false;

struct Params {
    len: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Storage element type: f32, or f16 when the context stores tensors in f16 (the runtime
// prepends `enable f16;` and retypes this alias); loads widen to f32, stores narrow.
alias Elem = f32;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> wide: array<f32>;
@group(0) @binding(2) var<storage, read_write> narrow: array<Elem>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * 256u;
    if i >= params.len {
        return;
    }
    if TO_F32 {
        wide[i] = f32(narrow[i]);
    } else {
        narrow[i] = Elem(wide[i]);
    }
}
