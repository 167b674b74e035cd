//! Each kernel's uniform parameters as one `#[repr(C)]` `Pod` struct mirroring the WGSL
//! `struct Params` of the files it names, field by field (a test reads every one of those
//! files with naga and checks names, offsets and size).

use crate::device::params::kernel_params;
use crate::error::Result;

/// `values` as u32 kernel parameters, or a limit error naming `op`.
pub(crate) fn u32s<const N: usize>(op: &'static str, values: [usize; N]) -> Result<[u32; N]> {
    let mut out = [0u32; N];
    for (o, v) in out.iter_mut().zip(values) {
        *o = super::u32_of(op, "a size parameter", v)?;
    }
    Ok(out)
}

kernel_params! {
    /// The 1x1 convs of both families.
    PointwiseParams ["blocked/pointwise_conv", "tiled/pointwise_conv", "tiled/pointwise_conv_vec4", "coop/pointwise_conv", "coop/pointwise_conv_emulated", "coop/pointwise_conv_8x8", "coop/pointwise_conv_8x8_emulated"] {
        n: u32, cin: u32, cout: u32, t_in: u32, t_out: u32, v: u32, t_stride: u32, _pad: u32,
    }
    /// The K x 1 convs of both families and the shared grouped one.
    TemporalParams [
        "blocked/temporal_conv", "shared/temporal_conv", "tiled/temporal_conv",
        "tiled/temporal_conv_vec4", "coop/temporal_conv", "coop/temporal_conv_emulated", "coop/temporal_conv_8x8", "coop/temporal_conv_8x8_emulated"] {
        n: u32, cin: u32, cout: u32, t_in: u32, t_out: u32, v: u32, kernel: u32, stride: u32,
        dilation: u32, padding: u32, groups: u32, _pad: u32,
    }
    /// conv3d of both families; `c_lo .. c_hi`: the input channels one dispatch sums.
    Conv3dParams ["blocked/conv3d", "tiled/conv3d", "tiled/conv3d_vec4", "coop/conv3d", "coop/conv3d_emulated", "coop/conv3d_8x8", "coop/conv3d_8x8_emulated"] {
        n: u32, cin: u32, cout: u32, d: u32, h: u32, w: u32, od: u32, oh: u32, ow: u32,
        kd: u32, kh: u32, kw: u32, sd: u32, sh: u32, sw: u32, pd: u32, ph: u32, pw: u32,
        c_lo: u32, c_hi: u32,
    }
    /// The node-collapsing K x V conv.
    NodeConvParams ["shared/node_conv"] {
        len: u32, cin: u32, cout: u32, t_in: u32, t_out: u32, v: u32, kernel: u32, stride: u32,
        padding: u32, groups: u32, _pad0: u32, _pad1: u32,
    }
    /// Kernels that need only their element count.
    LenParams ["shared/add", "shared/convert", "shared/elementwise"] {
        len: u32, _pad0: u32, _pad1: u32, _pad2: u32,
    }
    /// The sinusoidal encoding: F frequencies of C channels over T x V positions.
    EncodingParams ["shared/sinusoidal_encoding"] {
        len: u32, c: u32, f: u32, tv: u32,
    }
    /// The per-channel (or per channel and node) affine.
    AffineParams ["shared/channel_affine"] {
        len: u32, c: u32, t: u32, v: u32, c_stride: u32, v_stride: u32, _pad0: u32, _pad1: u32,
    }
    /// Adaptive average pooling and resizes over (T, V).
    ResampleParams ["shared/adaptive_avg_pool", "shared/resize"] {
        len: u32, t_in: u32, v_in: u32, t_out: u32, v_out: u32, nearest_t: f32, nearest_v: f32,
        _pad0: u32,
    }
    /// K x 1 max pooling along T.
    MaxPoolParams ["shared/max_pool_temporal"] {
        len: u32, c: u32, t_in: u32, t_out: u32, v: u32, kernel: u32, stride: u32, padding: u32,
    }
    /// 3D max pooling.
    MaxPool3dParams ["shared/max_pool3d"] {
        len: u32, d: u32, h: u32, w: u32, od: u32, oh: u32, ow: u32, kd: u32, kh: u32, kw: u32,
        sd: u32, sh: u32, sw: u32, pd: u32, ph: u32, pw: u32,
    }
    /// Layer norm: `n` samples of `len` values.
    LayerNormParams ["shared/layer_norm"] {
        n: u32, len: u32, _pad0: u32, _pad1: u32,
    }
    /// Up to 6 inputs concatenated into y at channel `dst_offset`; `ends`: each input's last
    /// channel + 1 within the part.
    ConcatParams ["shared/concat_channels"] {
        len: u32, rest: u32, cy: u32, dst_offset: u32, ends: [u32; 8],
    }
    /// `count` channels of x (cx channels) copied into y (cy channels).
    CopyParams ["shared/copy_channels"] {
        len: u32, count: u32, cx: u32, cy: u32, rest: u32, src_offset: u32, dst_offset: u32,
        _pad: u32,
    }
    /// The graph aggregations (PGCN's, and CTR-GC's shared kernel).
    AggregateParams ["shared/ctr_aggregate", "shared/graph_aggregate"] {
        len: u32, c: u32, t: u32, v: u32, subsets: u32, _pad0: u32, _pad1: u32, _pad2: u32,
    }
    /// The tiled family's CTR-GC aggregation.
    TiledAggregateParams ["tiled/ctr_aggregate"] {
        c: u32, t: u32, v: u32, subsets: u32,
    }
    /// CTR-GC's relations: `half` = S*R relation channels.
    RelationParams ["shared/ctr_relation"] {
        len: u32, half: u32, v: u32, _pad: u32,
    }
    /// PGCN's attention adjacency, summing products `k_lo .. k_hi`.
    AttentionParams ["shared/pgcn_attention"] {
        subsets: u32, ce: u32, t: u32, v: u32, k_lo: u32, k_hi: u32, _pad0: u32, _pad1: u32,
    }
    /// The tiled family's attention: `splits` workgroups of `chunk` products each.
    TiledAttentionParams ["tiled/pgcn_attention"] {
        subsets: u32, ce: u32, t: u32, v: u32, chunk: u32, splits: u32, _pad0: u32, _pad1: u32,
    }
    /// The tiled attention's finishing pass over its splits.
    AttentionFinishParams ["tiled/pgcn_attention_finish"] {
        len: u32, subsets: u32, vv: u32, splits: u32, products: u32, _pad0: u32, _pad1: u32,
        _pad2: u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::params::ParamsLayout;

    /// A member's scalar type and how many of it, looking through vectors and arrays.
    fn scalars(module: &naga::Module, ty: naga::Handle<naga::Type>) -> (String, u32) {
        let name = |s: &naga::Scalar| match (s.kind, s.width) {
            (naga::ScalarKind::Uint, 4) => "u32".to_string(),
            (naga::ScalarKind::Sint, 4) => "i32".into(),
            (naga::ScalarKind::Float, 4) => "f32".into(),
            other => format!("{other:?}"),
        };
        match &module.types[ty].inner {
            naga::TypeInner::Scalar(s) => (name(s), 1),
            naga::TypeInner::Vector { size, scalar } => (name(scalar), *size as u32),
            naga::TypeInner::Array {
                base,
                size: naga::ArraySize::Constant(n),
                ..
            } => {
                let (s, count) = scalars(module, *base);
                (s, count * n.get())
            }
            other => (format!("{other:?}"), 1),
        }
    }

    /// The member's type as the Rust field's is written: `u32`, or `[u32; 8]` for an array.
    fn rust_type(module: &naga::Module, ty: naga::Handle<naga::Type>) -> String {
        match scalars(module, ty) {
            (s, 1) if matches!(module.types[ty].inner, naga::TypeInner::Scalar(_)) => s,
            (s, n) => format!("[{s}; {n}]"),
        }
    }

    /// A params struct against the `struct Params` of every file it names: member names,
    /// offsets and types, and the size.
    fn check(p: &ParamsLayout) {
        for file in p.files {
            let path = format!("{}/kernels/{file}.wgsl", env!("CARGO_MANIFEST_DIR"));
            let source = std::fs::read_to_string(&path).unwrap();
            let module = naga::front::wgsl::parse_str(&source).unwrap();
            let (_, ty) = module
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some("Params"))
                .unwrap_or_else(|| panic!("{file}: no struct Params"));
            let naga::TypeInner::Struct { members, span } = &ty.inner else {
                panic!("{file}: Params is not a struct");
            };
            let wgsl: Vec<(&str, usize, String)> = members
                .iter()
                .map(|m| {
                    let name = m.name.as_deref().unwrap_or("");
                    (name, m.offset as usize, rust_type(&module, m.ty))
                })
                .collect();
            let rust: Vec<(&str, usize, String)> = p
                .fields
                .iter()
                .map(|&(n, o, t)| (n, o, t.to_string()))
                .collect();
            assert_eq!(
                wgsl, rust,
                "{file} vs {}: fields, offsets and types",
                p.name
            );
            assert_eq!(*span as usize, p.size, "{file} vs {}: size", p.name);
        }
    }

    fn all() -> impl Iterator<Item = &'static ParamsLayout> {
        PARAMS.iter().chain(crate::gpu_tensor::PARAMS)
    }

    #[test]
    fn every_params_struct_mirrors_its_wgsl_struct() {
        assert!(all().count() >= 20, "the registries lost their structs");
        all().for_each(check);
    }

    /// Every kernel with a `struct Params` is mirrored by some params struct.
    #[test]
    fn every_kernel_uniform_has_its_struct() {
        let named: std::collections::BTreeSet<&str> =
            all().flat_map(|p| p.files.iter().copied()).collect();
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("kernels");
        for dir in ["shared", "blocked", "tiled", "coop"] {
            for entry in std::fs::read_dir(root.join(dir)).unwrap() {
                let path = entry.unwrap().path();
                let source = std::fs::read_to_string(&path).unwrap();
                if !source.contains("struct Params") {
                    continue;
                }
                let stem = path.file_stem().unwrap().to_str().unwrap();
                let file = format!("{dir}/{stem}");
                assert!(
                    named.contains(file.as_str()),
                    "{file}.wgsl: no params struct names it"
                );
            }
        }
    }
}
