//! Graph convolution: PGCN's attention adjacency and node aggregation (`unit_gcn` of
//! `model/pgcn.py`), and TFGCN's CTR-GC relations and per-channel aggregation (`CTRGC` of
//! `model/tfgcn.py`). The 1x1 projections around them are ordinary pointwise convs.

use super::nctv;
use crate::error::{Error, Result};

/// Shape rule of [`Backend::pgcn_attention`](crate::backend::Backend::pgcn_attention): proj (N, 2*S*Ce, T, V), coef (S), adj (S, V, V) ->
/// (N, S, V, V).
pub fn pgcn_attention_shape(proj: &[usize], coef: &[usize], adj: &[usize]) -> Result<[usize; 4]> {
    const OP: &str = "pgcn_attention";
    let [n, c2, _, v] = nctv(OP, "proj", proj)?;
    let &[s] = coef else {
        return Err(Error::shape(OP, "coef of shape (S)", format!("{coef:?}")));
    };
    if s == 0 || c2 % (2 * s) != 0 {
        return Err(Error::shape(
            OP,
            format!("proj with 2*S*Ce channels for S = {s} subsets"),
            format!("{c2} channels"),
        ));
    }
    if adj != [s, v, v] {
        return Err(Error::shape(
            OP,
            format!("adj of shape [{s}, {v}, {v}]"),
            format!("{adj:?}"),
        ));
    }
    Ok([n, s, v, v])
}

/// Shape rule of [`Backend::graph_aggregate`](crate::backend::Backend::graph_aggregate): x (N, C, T, V), adj (N, S, V, V) -> (N, S*C, T, V).
pub fn graph_aggregate_shape(x: &[usize], adj: &[usize]) -> Result<[usize; 4]> {
    const OP: &str = "graph_aggregate";
    let [n, c, t, v] = nctv(OP, "x", x)?;
    match *adj {
        [an, s, a, b] if an == n && a == v && b == v && s > 0 => Ok([n, s * c, t, v]),
        _ => Err(Error::shape(
            OP,
            format!("adj of shape [{n}, S, {v}, {v}]"),
            format!("{adj:?}"),
        )),
    }
}

/// Shape rule of [`Backend::ctr_relation`](crate::backend::Backend::ctr_relation): proj (N, 2*S*R, 1, V) -> (N, S*R, 1, V*V).
pub fn ctr_relation_shape(proj: &[usize], subsets: usize) -> Result<[usize; 4]> {
    const OP: &str = "ctr_relation";
    let [n, c2, t, v] = nctv(OP, "proj", proj)?;
    if t != 1 || subsets == 0 || c2 % (2 * subsets) != 0 {
        return Err(Error::shape(
            OP,
            format!("proj of shape (N, 2*S*R, 1, V) for S = {subsets}"),
            format!("{proj:?}"),
        ));
    }
    Ok([n, c2 / 2, 1, v * v])
}

/// Shape rule of [`Backend::ctr_aggregate`](crate::backend::Backend::ctr_aggregate): x3 (N, S*C, T, V), adj (N, S*C, 1, V*V), pa (S, V, V),
/// shift (C), residual (N, C, T, V) -> (N, C, T, V).
pub fn ctr_aggregate_shape(
    x3: &[usize],
    adj: &[usize],
    pa: &[usize],
    shift: &[usize],
    residual: Option<&[usize]>,
) -> Result<[usize; 4]> {
    const OP: &str = "ctr_aggregate";
    let [n, sc, t, v] = nctv(OP, "x3", x3)?;
    let s = match *pa {
        [s, a, b] if s > 0 && a == v && b == v && sc % s == 0 => s,
        _ => {
            return Err(Error::shape(
                OP,
                format!("pa of shape [S, {v}, {v}] with S dividing {sc}"),
                format!("{pa:?}"),
            ));
        }
    };
    let c = sc / s;
    if adj != [n, sc, 1, v * v] {
        return Err(Error::shape(
            OP,
            format!("adj of shape [{n}, {sc}, 1, {}]", v * v),
            format!("{adj:?}"),
        ));
    }
    if shift != [c] {
        return Err(Error::shape(
            OP,
            format!("shift of shape [{c}]"),
            format!("{shift:?}"),
        ));
    }
    let out = [n, c, t, v];
    super::expect_shape(OP, "residual", residual, &out)?;
    Ok(out)
}

/// FLOPs of [`Backend::pgcn_attention`](crate::backend::Backend::pgcn_attention) into `out`
/// (N, S, V, V) from `proj` (N, 2 S Ce, T, V): Ce T multiply-adds per adjacency entry.
pub fn pgcn_attention_flops(out: [usize; 4], proj: &[usize]) -> u64 {
    let [n, s, v, _] = out;
    let ce = proj[1] / (2 * s).max(1);
    2 * (n * s * v * v * ce * proj[2]) as u64
}

/// FLOPs of [`Backend::graph_aggregate`](crate::backend::Backend::graph_aggregate) into
/// `out` (N, C, T, V): V multiply-adds per output.
pub fn graph_aggregate_flops(out: [usize; 4]) -> u64 {
    2 * (out.iter().product::<usize>() * out[3]) as u64
}

/// FLOPs of [`Backend::ctr_aggregate`](crate::backend::Backend::ctr_aggregate) into `out`
/// (N, C, T, V) over `subsets` adjacencies: S V multiply-adds per output.
pub fn ctr_aggregate_flops(out: [usize; 4], subsets: usize) -> u64 {
    2 * (out.iter().product::<usize>() * subsets * out[3]) as u64
}
