//! The tiled family's graph kernels' tile (`kernels/tiled/ctr_aggregate.wgsl`,
//! `kernels/tiled/pgcn_attention.wgsl`), in one place: the wrappers' limits and loop-trip
//! rules read it, and a test checks it against the kernels' own `const`s and workgroup size.

/// A workgroup of `lanes` x `rows` invocations, a lane per node (so at most `lanes` nodes),
/// staging two tiles of `tile` f32 in workgroup memory; ctr_aggregate's workgroup owns
/// `frames` frames of one channel, pgcn_attention's sums its products `step` at a time, at
/// most `chunk` per workgroup.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct GraphTiling {
    pub(super) lanes: usize,
    pub(super) rows: usize,
    pub(super) tile: usize,
    pub(super) frames: usize,
    pub(super) step: usize,
    pub(super) chunk: usize,
}

/// The kernels' tile. `chunk`, 64 steps of 32: the models' units at T = 120 (Ce * T = 1,920)
/// stay one dispatch, and a longer sequence's serial loop is split over workgroups instead
/// of growing with T (a wrapper choice: the kernel takes any multiple of `step`).
pub(super) const GRAPH_TILING: GraphTiling = GraphTiling {
    lanes: 32,
    rows: 8,
    tile: 1024,
    frames: 32,
    step: 32,
    chunk: 2048,
};

impl GraphTiling {
    /// Invocations per workgroup.
    pub(super) const fn threads(self) -> usize {
        self.lanes * self.rows
    }

    /// Workgroup memory: the two staged tiles.
    pub(super) const fn workgroup_bytes(self) -> u32 {
        (2 * self.tile * 4) as u32
    }

    /// The most nodes a graph may have for these kernels; wider ones run the shared ones.
    pub(super) const fn max_nodes(self) -> usize {
        self.lanes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `const NAME: u32 = ...;` values and the workgroup size of a kernel.
    fn constants(file: &str) -> (std::collections::BTreeMap<String, u64>, [u32; 3]) {
        let path = format!("{}/kernels/tiled/{file}.wgsl", env!("CARGO_MANIFEST_DIR"));
        let module = naga::front::wgsl::parse_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let values = module
            .constants
            .iter()
            .filter_map(|(_, c)| {
                let naga::Expression::Literal(naga::Literal::U32(v)) =
                    module.global_expressions[c.init]
                else {
                    return None;
                };
                Some((c.name.clone()?, v as u64))
            })
            .collect();
        (values, module.entry_points[0].workgroup_size)
    }

    #[test]
    fn the_tiling_is_the_kernels_own() {
        let t = GRAPH_TILING;
        for file in ["ctr_aggregate", "pgcn_attention"] {
            let (c, wg) = constants(file);
            assert_eq!(
                wg,
                [t.lanes as u32, t.rows as u32, 1],
                "{file}: workgroup size"
            );
            assert_eq!(c["ROWS"], t.rows as u64, "{file}: ROWS");
            assert_eq!(c["THREADS"], t.threads() as u64, "{file}: THREADS");
            assert_eq!(c["TILE"], t.tile as u64, "{file}: TILE");
            assert!(
                t.tile >= t.lanes * t.lanes,
                "{file}: a V x V adjacency fits a tile"
            );
        }
        assert_eq!(constants("ctr_aggregate").0["FRAMES"], t.frames as u64);
        assert_eq!(constants("pgcn_attention").0["STEP"], t.step as u64);
        assert_eq!(t.chunk % t.step, 0, "a chunk is whole steps");
    }
}
