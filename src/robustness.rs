//! The paper's robustness experiment: a fraction of the nodes of every frame removed at random
//! (all three coordinates zeroed, as an absent object is), seeded.

use mmgcn_reference::HostTensor;

/// `motion` (N, 3, T, V, 1) with `round(fraction * V)` distinct nodes of every frame of every
/// window zeroed, chosen by a generator seeded with `seed` (the same seed removes the same
/// nodes). `fraction` is clamped to [0, 1].
pub fn drop_nodes(motion: &HostTensor, fraction: f64, seed: u64) -> HostTensor {
    let s = motion.shape();
    let (n, c, t, v) = (s[0], s[1], s[2], s[3]);
    let k = (fraction.clamp(0.0, 1.0) * v as f64).round() as usize;
    let mut out = motion.clone();
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    let mut next = move |bound: usize| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % bound as u64) as usize
    };
    let mut nodes: Vec<usize> = (0..v).collect();
    let data = out.data_mut();
    for b in 0..n {
        for f in 0..t {
            // A partial Fisher-Yates shuffle: the first k of `nodes` are the removed ones.
            for i in 0..k {
                let j = i + next(v - i);
                nodes.swap(i, j);
            }
            for &node in &nodes[..k] {
                for ch in 0..c {
                    data[((b * c + ch) * t + f) * v + node] = 0.0;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_number_of_nodes_is_zeroed_per_frame_reproducibly() {
        let m = HostTensor::from_fn([2, 3, 40, 26, 1], |i| 1.0 + (i % 17) as f32);
        for (eta, k) in [(0.0, 0), (0.1, 3), (0.25, 7)] {
            let d = drop_nodes(&m, eta, 5);
            for b in 0..2 {
                for f in 0..40 {
                    let zero = (0..26)
                        .filter(|&v| {
                            (0..3).all(|c| d.data()[((b * 3 + c) * 40 + f) * 26 + v] == 0.0)
                        })
                        .count();
                    assert_eq!(zero, k, "eta {eta}, window {b}, frame {f}");
                }
            }
            assert_eq!(d.data(), drop_nodes(&m, eta, 5).data(), "seeded");
        }
        assert_ne!(
            drop_nodes(&m, 0.25, 5).data(),
            drop_nodes(&m, 0.25, 6).data()
        );
    }
}
