//! Graph convolution pieces: PGCN's attention adjacency and node aggregation, TFGCN's CTR-GC
//! relation, expansion-free aggregation. Shapes are (N, C, T, V); adjacencies are (V, V)
//! row-major with the *source* node first for PGCN (`y[w] = sum_v x[v] A[v, w]`) and the
//! *target* node first for CTR-GC (`y[u] = sum_v A[u, v] x[v]`), as the authors' code has it.

use crate::HostTensor;

/// PGCN's data-dependent adjacency, one per subset i:
/// `out[n, i, v, w] = sigmoid(coef[i] * S / (Ce*T)) + adj[i, v, w]` with
/// `S = sum_{c, t} a_i[n, c, t, v] * b_i[n, c, t, w]`.
///
/// proj: (N, 2*S*Ce, T, V) holding a_0..a_{S-1} then b_0..b_{S-1}, Ce channels each;
/// coef: S scalars; adj: (S, V, V) (the fixed A plus the learned PA). Out: (N, S, V, V).
pub fn pgcn_attention(
    proj: &HostTensor<f64>,
    coef: &[f64],
    adj: &HostTensor<f64>,
) -> HostTensor<f64> {
    let [n, c2, t, v] = proj.dims4("pgcn_attention");
    let s = coef.len();
    assert!(
        s > 0 && c2 % (2 * s) == 0,
        "pgcn_attention: {c2} channels for {s} subsets"
    );
    assert_eq!(adj.shape(), [s, v, v], "pgcn_attention: adj");
    let ce = c2 / (2 * s);
    let p = proj.data();
    let at = |n: usize, ch: usize, t_: usize, node: usize| p[((n * c2 + ch) * t + t_) * v + node];
    let scale = 1.0 / (ce * t) as f64;
    HostTensor::from_fn([n, s, v, v], |idx| {
        let w = idx % v;
        let vv = (idx / v) % v;
        let i = (idx / (v * v)) % s;
        let nn = idx / (v * v * s);
        let mut acc = 0.0f64;
        for c in 0..ce {
            for tt in 0..t {
                acc += at(nn, i * ce + c, tt, vv) * at(nn, (s + i) * ce + c, tt, w);
            }
        }
        let z = coef[i] * acc * scale;
        1.0 / (1.0 + (-z).exp()) + adj.data()[(i * v + vv) * v + w]
    })
}

/// `y[n, i*C + c, t, w] = sum_v x[n, c, t, v] * adj[n, i, v, w]`: the node aggregation of every
/// subset, stacked along channels so one 1x1 conv over S*C channels sums the subsets.
///
/// x: (N, C, T, V); adj: (N, S, V, V). Out: (N, S*C, T, V).
pub fn graph_aggregate(x: &HostTensor<f64>, adj: &HostTensor<f64>) -> HostTensor<f64> {
    let [n, c, t, v] = x.dims4("graph_aggregate");
    let [an, s, av, aw] = adj.dims4("graph_aggregate adj");
    assert!(
        an == n && av == v && aw == v,
        "graph_aggregate: adj {:?}",
        adj.shape()
    );
    let (xd, ad) = (x.data(), adj.data());
    HostTensor::from_fn([n, s * c, t, v], |idx| {
        let w = idx % v;
        let tt = (idx / v) % t;
        let ch = (idx / (v * t)) % (s * c);
        let nn = idx / (v * t * s * c);
        let (i, cc) = (ch / c, ch % c);
        let row = ((nn * c + cc) * t + tt) * v;
        let a = ((nn * s + i) * v) * v;
        (0..v).map(|u| xd[row + u] * ad[a + u * v + w]).sum::<f64>()
    })
}

/// CTR-GC's channel relations: `m[n, k*R + r, 0, u*V + v] = tanh(p1[u] - p2[v])` with
/// `p1 = proj[n, k*R + r, 0, :]` and `p2 = proj[n, S*R + k*R + r, 0, :]`.
///
/// proj: (N, 2*S*R, 1, V) (the time-mean projections conv1 of every subset, then conv2).
/// Out: (N, S*R, 1, V*V).
pub fn ctr_relation(proj: &HostTensor<f64>, subsets: usize) -> HostTensor<f64> {
    let [n, c2, one, v] = proj.dims4("ctr_relation");
    assert!(
        one == 1 && c2 % (2 * subsets) == 0,
        "ctr_relation: {:?}",
        proj.shape()
    );
    let half = c2 / 2;
    let p = proj.data();
    HostTensor::from_fn([n, half, 1, v * v], |idx| {
        let vv = idx % v;
        let u = (idx / v) % v;
        let ch = (idx / (v * v)) % half;
        let nn = idx / (v * v * half);
        let a = p[(nn * c2 + ch) * v + u];
        let b = p[(nn * c2 + half + ch) * v + vv];
        (a - b).tanh()
    })
}

/// CTR-GC's per-channel aggregation summed over subsets, then shift, residual and ReLU:
/// `y[n, c, t, u] = act(shift[c] + res[n, c, t, u] + sum_{k, v} (adj[n, k*C + c, 0, u*V + v] + pa[k, u, v]) * x3[n, k*C + c, t, v])`.
///
/// x3: (N, S*C, T, V); adj: (N, S*C, 1, V*V); pa: (S, V, V); shift: (C); residual: (N, C, T, V).
pub fn ctr_aggregate(
    x3: &HostTensor<f64>,
    adj: &HostTensor<f64>,
    pa: &HostTensor<f64>,
    shift: &[f64],
    residual: Option<&HostTensor<f64>>,
    relu: bool,
) -> HostTensor<f64> {
    let [n, sc, t, v] = x3.dims4("ctr_aggregate");
    let s = pa.shape()[0];
    let c = sc / s;
    assert_eq!(adj.shape(), [n, sc, 1, v * v], "ctr_aggregate: adj");
    assert_eq!(pa.shape(), [s, v, v], "ctr_aggregate: pa");
    assert_eq!(shift.len(), c, "ctr_aggregate: shift");
    let (xd, ad, pd) = (x3.data(), adj.data(), pa.data());
    HostTensor::from_fn([n, c, t, v], |idx| {
        let u = idx % v;
        let tt = (idx / v) % t;
        let cc = (idx / (v * t)) % c;
        let nn = idx / (v * t * c);
        let mut acc = shift[cc];
        if let Some(r) = residual {
            acc += r.data()[idx];
        }
        for k in 0..s {
            let ch = nn * sc + k * c + cc;
            for vv in 0..v {
                let a = ad[ch * v * v + u * v + vv] + pd[(k * v + u) * v + vv];
                acc += a * xd[(ch * t + tt) * v + vv];
            }
        }
        if relu { acc.max(0.0) } else { acc }
    })
}
