//! The tile choices of the GEMM-shaped convs: each op's candidates on a context's kernels,
//! what a candidate runs (kernel and tiling) on one call's shapes, and the rule's default.

use super::super::blocked_tiles as blocked;
use super::super::gemm::{Gemm, Tiling, tiled_tiling};
use super::super::tiled_tiles as tiled;
use super::call::{TunedCall, TunedOp};

/// One tile choice.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Candidate {
    /// The blocked family's kernel at `wg` (columns, rows) invocations (`WG_X`, `WG_Y`); the
    /// register blocks are the generated kernel's.
    Blocked { wg: (u32, u32) },
    /// The tiled family's kernel at `wg` x `wg` invocations (`WG`), `step` depth indices a step
    /// (`STEP`); `vec4`: its vec4 variant where the shapes keep vec4s aligned.
    Tiled { wg: u32, step: u32, vec4: bool },
    /// The coop family's kernel at its tile (the adapter's subgroup size).
    Coop,
}

/// A candidate an op runs, and whether it is checked to fit its kernel (a cached or tuned
/// choice) or run as given (a measurement's forced candidate).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pick {
    pub candidate: Candidate,
    pub checked: bool,
}

/// The blocked family's workgroup shapes (columns x rows).
const BLOCKED_WGS: [(u32, u32); 5] = [(8, 2), (4, 4), (16, 1), (8, 4), (4, 2)];

/// The tiled family's workgroup edges and steps: 8 or 16 (32 or 64 output tiles), steps of
/// 8 to 32 depth indices (2 to 16 KiB of workgroup memory).
const TILED_WGS: [u32; 2] = [8, 16];
const TILED_STEPS: [u32; 3] = [8, 16, 32];

impl Candidate {
    /// The name the cache and the reports use: `blocked 8x2`, `tiled 16/16 vec4`, `coop`.
    pub fn label(self) -> String {
        match self {
            Self::Blocked { wg: (x, y) } => format!("blocked {x}x{y}"),
            Self::Tiled { wg, step, vec4 } => {
                format!("tiled {wg}/{step}{}", if vec4 { " vec4" } else { "" })
            }
            Self::Coop => "coop".into(),
        }
    }

    /// The candidate a label names; None for anything else.
    pub fn parse(label: &str) -> Option<Self> {
        let mut words = label.split_whitespace();
        let c = match (words.next()?, words.next()) {
            ("coop", None) => Self::Coop,
            ("blocked", Some(wg)) => {
                let (x, y) = wg.split_once('x')?;
                Self::Blocked {
                    wg: (x.parse().ok()?, y.parse().ok()?),
                }
            }
            ("tiled", Some(tile)) => {
                let (wg, step) = tile.split_once('/')?;
                Self::Tiled {
                    wg: wg.parse().ok()?,
                    step: step.parse().ok()?,
                    vec4: false,
                }
            }
            _ => return None,
        };
        match (c, words.next(), words.next()) {
            (c, None, _) => Some(c),
            (Self::Tiled { wg, step, .. }, Some("vec4"), None) => Some(Self::Tiled {
                wg,
                step,
                vec4: true,
            }),
            _ => None,
        }
    }

    /// Whether the tiled template's loads divide evenly at this tile: every invocation loads
    /// 4 x step / wg values of each block a step (a whole number of vec4s for the variant).
    pub(in crate::backend::gpu) fn tiled_fits(wg: u32, step: u32, vec4: bool) -> bool {
        let values = 4 * step;
        let fits = values.is_multiple_of(wg) && values >= wg && step.is_multiple_of(4);
        fits && (!vec4 || (step.is_multiple_of(wg) && step >= wg))
    }

    /// Whether the workgroup fits `limits` (and has invocations): invocations, each axis,
    /// workgroup memory.
    pub fn fits_limits(self, limits: &wgpu::Limits) -> bool {
        let (x, y, bytes) = match self {
            Self::Blocked { wg } => (wg.0, wg.1, 0),
            Self::Tiled { wg, step, .. } => (wg, wg, 2 * wg * tiled::PER * step * 4),
            Self::Coop => return true,
        };
        x >= 1
            && y >= 1
            && x * y <= limits.max_compute_invocations_per_workgroup
            && x <= limits.max_compute_workgroup_size_x
            && y <= limits.max_compute_workgroup_size_y
            && bytes <= limits.max_compute_workgroup_storage_size
    }

    /// A tiled candidate's tiling, where its loads divide evenly; None for the others.
    pub(in crate::backend::gpu) fn tiling(self) -> Option<Tiling> {
        match self {
            Self::Tiled { wg, step, vec4 } => {
                Self::tiled_fits(wg, step, vec4).then_some(Tiling::tiled(wg, step))
            }
            _ => None,
        }
    }
}

/// Every candidate of `call` on the kernels `gemm`, in a fixed order (the rule's default
/// among them); the caller drops those beyond the adapter's limits.
pub(crate) fn candidates(gemm: Gemm<'_>, call: &TunedCall) -> Vec<Candidate> {
    let tiled = || {
        let mut all = Vec::new();
        for wg in TILED_WGS {
            for step in TILED_STEPS {
                for vec4 in [false, true] {
                    // conv3d picks its vec4 variant per channel range itself: only the tiles
                    // whose vec4 loads divide evenly.
                    let vec4 = vec4 && call.op != TunedOp::Conv3d;
                    let fits = Candidate::tiled_fits(wg, step, vec4 || call.op == TunedOp::Conv3d);
                    let c = Candidate::Tiled { wg, step, vec4 };
                    if fits && (!vec4 || call.vec4_aligned()) && !all.contains(&c) {
                        all.push(c);
                    }
                }
            }
        }
        all
    };
    match gemm {
        Gemm::Blocked => BLOCKED_WGS
            .iter()
            .map(|&wg| Candidate::Blocked { wg })
            .collect(),
        Gemm::Tiled => tiled(),
        Gemm::Coop(_) => std::iter::once(Candidate::Coop).chain(tiled()).collect(),
    }
}

/// What the rule (no tuning) runs for `call` on `gemm`, as a candidate.
pub(crate) fn default_candidate(gemm: Gemm<'_>, call: &TunedCall) -> Candidate {
    let tiled = tiled_tiling(call.cout());
    let Tiling::Tiled { wg, step, .. } = tiled else {
        unreachable!("tiled_tiling is a tiled tiling")
    };
    match gemm {
        Gemm::Blocked if call.op == TunedOp::Conv3d => Candidate::Blocked {
            wg: blocked::CONV3D_WG,
        },
        Gemm::Blocked => Candidate::Blocked {
            wg: blocked::POINTWISE_WG,
        },
        Gemm::Tiled => Candidate::Tiled {
            wg,
            step,
            vec4: call.op != TunedOp::Conv3d && call.vec4_aligned(),
        },
        Gemm::Coop(_) => Candidate::Coop,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_round_trip_and_nothing_else_parses() {
        for c in [
            Candidate::Blocked { wg: (8, 2) },
            Candidate::Tiled {
                wg: 16,
                step: 32,
                vec4: true,
            },
            Candidate::Tiled {
                wg: 8,
                step: 8,
                vec4: false,
            },
            Candidate::Coop,
        ] {
            assert_eq!(Candidate::parse(&c.label()), Some(c), "{}", c.label());
        }
        for bad in [
            "",
            "tiled",
            "tiled 16",
            "tiled 16/x",
            "coop vec4",
            "blocked 8",
            "tiled 8/8 vec8",
        ] {
            assert_eq!(Candidate::parse(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn tiled_tiles_load_evenly() {
        assert!(Candidate::tiled_fits(16, 16, true));
        assert!(Candidate::tiled_fits(16, 8, false));
        // 16 x 16 invocations, steps of 8: half a vec4 each.
        assert!(!Candidate::tiled_fits(16, 8, true));
        assert_eq!(
            tiled::PER,
            4,
            "the fit rule assumes 4 x 4 outputs per invocation"
        );
    }
}
