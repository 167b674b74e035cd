//! A skeleton-and-objects graph: a node count and an inward edge list as data (a
//! [`crate::layout::Layout`]'s links), and the three adjacency matrices the encoders add their
//! learned parts to.

use mmgcn_reference::HostTensor;

use crate::error::{Error, Result};

/// A graph description: `num_nodes` nodes and inward (child, parent) links. Outward links are
/// the reverses. Nodes without links (the objects) get self-loops only.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Graph {
    num_nodes: usize,
    inward: Vec<(usize, usize)>,
}

impl Graph {
    /// A graph from its node count and inward (child, parent) links.
    pub fn new(num_nodes: usize, inward: Vec<(usize, usize)>) -> Result<Self> {
        if num_nodes == 0 {
            return Err(Error::Invalid {
                what: "graph".into(),
                message: "a graph needs at least one node".into(),
            });
        }
        if let Some(&(i, j)) = inward
            .iter()
            .find(|&&(i, j)| i >= num_nodes || j >= num_nodes)
        {
            return Err(Error::Invalid {
                what: "graph".into(),
                message: format!("link ({i}, {j}) names a node outside 0..{num_nodes}"),
            });
        }
        if let Some(&(i, _)) = inward.iter().find(|&&(i, j)| i == j) {
            return Err(Error::Invalid {
                what: "graph".into(),
                message: format!(
                    "link ({i}, {i}) is a self-loop; the identity subset already holds those"
                ),
            });
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(&(i, j)) = inward
            .iter()
            .find(|&&(i, j)| !seen.insert((i.min(j), i.max(j))))
        {
            return Err(Error::Invalid {
                what: "graph".into(),
                message: format!(
                    "link ({i}, {j}) appears twice (as ({i}, {j}) or ({j}, {i})); each pair of \
                     nodes is linked once, the outward subset holds the reverse"
                ),
            });
        }
        Ok(Self { num_nodes, inward })
    }

    pub fn num_nodes(&self) -> usize {
        self.num_nodes
    }

    pub fn inward(&self) -> &[(usize, usize)] {
        &self.inward
    }

    /// (3, V, V): identity, normalised inward, normalised outward. A link (i, j) sets
    /// `M[j][i] = 1`; each matrix is then divided by its column sums (zero columns stay zero).
    /// In f32, as the authors' code keeps it (`A.astype(np.float32)` of the f64 quotients:
    /// each entry 1/d correctly rounded, the same number an f32 division gives).
    pub fn adjacency(&self) -> HostTensor {
        let v = self.num_nodes;
        let mut a = HostTensor::zeros([3, v, v]);
        let data = a.data_mut();
        for i in 0..v {
            data[i * v + i] = 1.0;
        }
        for (subset, reversed) in [(1, false), (2, true)] {
            let m = &mut data[subset * v * v..(subset + 1) * v * v];
            for &(child, parent) in &self.inward {
                let (i, j) = if reversed {
                    (parent, child)
                } else {
                    (child, parent)
                };
                m[j * v + i] = 1.0;
            }
            for col in 0..v {
                let sum: f32 = (0..v).map(|row| m[row * v + col]).sum();
                if sum > 0.0 {
                    for row in 0..v {
                        m[row * v + col] /= sum;
                    }
                }
            }
        }
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bimacs_adjacency_by_hand() {
        // The bimacs graph (layouts/bimacs.json): 12 linked body joints, 14 objects.
        let a = crate::layout::Layout::bimacs().graph().adjacency();
        assert_eq!(a.shape(), &[3, 26, 26]);
        // Identity.
        assert_eq!(a.at(&[0, 7, 7]), 1.0);
        assert_eq!(a.at(&[0, 7, 6]), 0.0);
        // Inward (4, 3): M[3][4] = 1, column 4 has one link.
        assert_eq!(a.at(&[1, 3, 4]), 1.0);
        assert_eq!(a.at(&[1, 4, 3]), 0.0);
        // Outward: the Neck (1) is the parent of 2, 0 and 5, so column 1 holds three 1/3.
        for child in [0, 2, 5] {
            assert!((a.at(&[2, child, 1]) - 1.0 / 3.0).abs() < 1e-7);
        }
        // The MidHip (5) is the parent of 6 and 7: 1/2 each.
        assert_eq!(a.at(&[2, 6, 5]), 0.5);
        // Objects: nothing but the self-loop.
        for obj in 12..26 {
            for s in 1..3 {
                assert!(
                    (0..26).all(|u| a.at(&[s, u, obj]) == 0.0 && a.at(&[s, obj, u]) == 0.0),
                    "object {obj} subset {s}"
                );
            }
        }
        // Every non-empty column of the link subsets sums to 1.
        for s in 1..3 {
            for col in 0..26 {
                let sum: f32 = (0..26).map(|r| a.at(&[s, r, col])).sum();
                assert!(
                    sum == 0.0 || (sum - 1.0).abs() < 1e-6,
                    "subset {s} column {col}: {sum}"
                );
            }
        }
    }

    #[test]
    fn a_custom_skeleton_and_bad_links() {
        let g = Graph::new(3, vec![(1, 0), (2, 0)]).unwrap();
        let a = g.adjacency();
        assert_eq!(a.at(&[1, 0, 1]), 1.0);
        assert_eq!(a.at(&[2, 1, 0]), 0.5);
        let e = Graph::new(3, vec![(1, 3)]).unwrap_err().to_string();
        assert!(e.contains("(1, 3)") && e.contains("0..3"), "{e}");
        assert!(
            Graph::new(3, vec![(2, 2)])
                .unwrap_err()
                .to_string()
                .contains("self-loop")
        );
        assert!(Graph::new(0, vec![]).is_err());
    }
}
