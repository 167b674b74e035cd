//! Autotuning of the GEMM-shaped convs' tiles on the adapter a context runs on.
//!
//! Each tunable op declares its candidates ([`candidates_on`]: the tiled family's workgroup
//! edges, steps and vec4 loads, the blocked family's workgroup shapes, the coop family's tile
//! or the tiled family's); [`measure`] checks each against the f64 reference on the call's
//! shapes and times the right ones; the fastest becomes the context's choice for the call's
//! shape class ([`TunedCall::class`]) and is kept in the tuning cache
//! ([`crate::device::tune_cache`]) under the adapter, driver, kernel family, precision and the
//! hash of the op's kernel sources. A context reads the cache when its executor starts
//! ([`load_cache`]); `MMGCN_TUNE` ([`TuneMode`]) says whether it may, and whether it tunes a
//! shape class by itself the first time it meets one.

pub(super) mod call;
pub(super) mod candidates;
mod measure;

use std::sync::{Arc, Mutex};

pub use call::{OpParams, TunedCall, TunedOp};
pub use candidates::{Candidate, Pick};
use candidates::{candidates, default_candidate};
pub use measure::{
    Measured, Outcome, Reference64, Timer, Trial, TuneOptions, check_bound, measure_against,
    measure_with, reference_of,
};

use super::Gpu;
use super::gemm::Gemm;
use crate::device::tune_cache::{self, CacheEntry, CacheRead};
use crate::device::{ChoiceSource, Context, TuneMode, TunedChoice};
use crate::error::Result;

/// The calls a forward made, in order, for `mmgcn tune` to measure.
pub type Observed = Arc<Mutex<Vec<TunedCall>>>;

/// `call`'s candidates on `ctx`'s kernels (before the adapter's limits are applied).
pub fn candidates_on(ctx: &Context, call: &TunedCall) -> Vec<Candidate> {
    candidates(super::coop::gemm(ctx), call)
}

/// What the rule runs for `call` on `ctx`, as a candidate.
pub fn default_on(ctx: &Context, call: &TunedCall) -> Candidate {
    default_candidate(super::coop::gemm(ctx), call)
}

/// Whether `call`'s kernels on `ctx` have tile choices.
pub fn tunable_on(ctx: &Context, call: &TunedCall) -> bool {
    call.tunable(super::coop::gemm(ctx))
}

/// Measures every candidate of `call` on `gpu`'s context.
pub fn measure(gpu: &Gpu, call: &TunedCall, options: TuneOptions) -> Result<Measured> {
    measure_against(
        gpu,
        call,
        &reference_of(call)?,
        &candidates_on(gpu.context(), call),
        options,
    )
}

/// What a context's op runs for `call` (None for an untunable call): the measurement's
/// forced candidate, else the context's choice for the call's class (tuned now when the mode
/// is on-first-use and there is none); None: the rule's.
pub(super) fn pick(gpu: &Gpu, gemm: Gemm<'_>, call: &TunedCall) -> Option<Pick> {
    // Before the forced candidate: a grouped K x 1 conv has none of the kernels it names.
    if !call.tunable(gemm) {
        return None;
    }
    if let Some(candidate) = gpu.forced {
        return Some(Pick {
            candidate,
            checked: false,
        });
    }
    if let Some(observed) = &gpu.observer {
        observed
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(call.clone());
    }
    let tuned = gpu.context().tuned();
    let choice = match (tuned.get(&call.class()), tuned.mode()) {
        (Some(c), _) => Candidate::parse(&c.candidate),
        (None, TuneMode::OnFirstUse) => tune_on_first_use(gpu, call),
        (None, _) => None,
    }?;
    Some(Pick {
        candidate: choice,
        checked: true,
    })
}

/// Tunes `call`'s class now (what was recorded is submitted first), keeping the winner; a
/// failure is a warning and the rule's choice.
fn tune_on_first_use(gpu: &Gpu, call: &TunedCall) -> Option<Candidate> {
    let outcome = gpu
        .context()
        .wait()
        .and_then(|()| tune_and_keep(gpu, call, TuneOptions::default()));
    match outcome {
        Ok(m) => m.winner,
        Err(e) => {
            gpu.context().tuned().warn(format!(
                "tuning {} failed, its rule runs: {e}",
                call.class()
            ));
            None
        }
    }
}

/// Measures `call` and makes the winner the context's choice for its class, kept in the
/// cache file (when there is one; a cache that cannot be written is a warning). Where no
/// candidate was right the rule's default is kept, so the class is not measured again.
pub fn tune_and_keep(gpu: &Gpu, call: &TunedCall, options: TuneOptions) -> Result<Measured> {
    let m = measure(gpu, call, options)?;
    keep(gpu.context(), &m);
    if let Some(path) = cache_path(gpu.context()) {
        let entry = cache_entry(gpu.context(), &m);
        if let Err(e) = tune_cache::write_merged(&path, &[entry]) {
            gpu.context()
                .tuned()
                .warn(format!("the tuning cache was not written: {e}"));
        }
    }
    Ok(m)
}

/// The context's choice for `m`'s class becomes `m`'s winner (or its default).
pub fn keep(ctx: &Context, m: &Measured) {
    let chosen = m.winner.unwrap_or(m.default);
    let seconds = m.seconds_of(chosen).unwrap_or(0.0);
    ctx.tuned().insert(
        m.call.class(),
        TunedChoice {
            candidate: chosen.label(),
            source: ChoiceSource::Measured,
            seconds,
            default_seconds: m.seconds_of(m.default).unwrap_or(seconds),
        },
    );
}

/// What a context is measured as: adapter, backend, driver, kernel family and precision.
pub fn identity(ctx: &Context) -> CacheEntry {
    let a = ctx.adapter();
    CacheEntry {
        adapter: a.name.clone(),
        backend: format!("{:?}", a.backend),
        driver: a.driver.clone(),
        driver_info: a.driver_info.clone(),
        kernels: ctx.kernel_family().name().into(),
        precision: ctx.precision().to_string(),
        kernel_hash: String::new(),
        key: String::new(),
        candidate: String::new(),
        seconds: 0.0,
        default_seconds: 0.0,
    }
}

/// The hash of the kernel sources `key`'s op runs on `ctx` (every tunable op's for a key of
/// no op, such as `--device auto`'s).
pub fn kernel_hash(ctx: &Context, key: &str) -> String {
    let gemm = super::coop::gemm(ctx);
    let op = TunedOp::ALL
        .into_iter()
        .find(|op| key.split_whitespace().next() == Some(op.name()));
    let ops: Vec<TunedOp> = op.map_or(TunedOp::ALL.to_vec(), |op| vec![op]);
    let sources: Vec<&str> = ops
        .into_iter()
        .flat_map(|op| match op {
            TunedOp::Pointwise => super::conv::tuned_sources(gemm, true),
            TunedOp::Temporal => super::conv::tuned_sources(gemm, false),
            TunedOp::Conv3d => super::volume::tuned_sources(gemm),
        })
        .collect();
    tune_cache::source_hash(sources)
}

/// `m` as a cache entry for `ctx`.
pub fn cache_entry(ctx: &Context, m: &Measured) -> CacheEntry {
    let chosen = m.winner.unwrap_or(m.default);
    let seconds = m.seconds_of(chosen).unwrap_or(0.0);
    let key = m.call.class();
    CacheEntry {
        kernel_hash: kernel_hash(ctx, &key),
        candidate: chosen.label(),
        seconds,
        default_seconds: m.seconds_of(m.default).unwrap_or(seconds),
        key,
        ..identity(ctx)
    }
}

/// Why a cache entry of this adapter is not taken.
enum Refusal {
    Driver,
    Kernels,
    Unknown,
}

/// Whether `e` may be taken by `ctx` (`me` its identity): None for another adapter, family
/// or precision (a shared cache's other entries, silently skipped).
fn judge(
    ctx: &Context,
    me: &CacheEntry,
    e: &CacheEntry,
) -> Option<std::result::Result<(), Refusal>> {
    let mine = (&e.adapter, &e.backend, &e.kernels, &e.precision)
        == (&me.adapter, &me.backend, &me.kernels, &me.precision);
    if !mine {
        return None;
    }
    Some(
        if (&e.driver, &e.driver_info) != (&me.driver, &me.driver_info) {
            Err(Refusal::Driver)
        } else if e.kernel_hash != kernel_hash(ctx, &e.key) {
            Err(Refusal::Kernels)
        } else if !known_choice(ctx, e) {
            Err(Refusal::Unknown)
        } else {
            Ok(())
        },
    )
}

/// Whether `e` names a choice this version has for its key on `ctx`'s kernels.
fn known_choice(ctx: &Context, e: &CacheEntry) -> bool {
    if e.key.starts_with(AUTO_KEY) {
        return matches!(e.candidate.as_str(), "gpu" | "cpu");
    }
    let gemm = super::coop::gemm(ctx);
    let op_known = TunedOp::ALL
        .iter()
        .any(|op| e.key.split_whitespace().next() == Some(op.name()));
    let family = matches!(
        (Candidate::parse(&e.candidate), gemm),
        (Some(Candidate::Blocked { .. }), Gemm::Blocked)
            | (Some(Candidate::Tiled { .. }), Gemm::Tiled | Gemm::Coop(_))
            | (Some(Candidate::Coop), Gemm::Coop(_))
    );
    op_known && family
}

/// The prefix of `--device auto`'s keys (`auto pgcn`).
pub const AUTO_KEY: &str = "auto ";

/// Reads the tuning cache into `ctx` once (nothing when the mode is off or there is no
/// cache file): this adapter's entries for its driver, family, precision and kernel sources.
/// A corrupt or foreign file, and entries measured on another driver or other kernels, are
/// ignored with one warning.
pub fn load_cache(ctx: &Context) {
    ctx.tuned().load_once(|| {
        if ctx.tuned().mode() == TuneMode::Off {
            return;
        }
        if let Some(path) = cache_path(ctx) {
            load_cache_from(ctx, &path);
        }
    });
}

/// The cache file `ctx` reads and writes: the one its [`TunedChoices`](crate::device::TunedChoices)
/// were given, else [`tune_cache::default_path`].
pub fn cache_path(ctx: &Context) -> Option<std::path::PathBuf> {
    ctx.tuned().cache_path_or(tune_cache::default_path)
}

/// Takes `path`'s entries for `ctx` (as [`load_cache`] does, but every time it is called).
pub fn load_cache_from(ctx: &Context, path: &std::path::Path) {
    let (entries, malformed) = match tune_cache::read(path) {
        CacheRead::Missing => return,
        CacheRead::Refused(why) => {
            ctx.tuned().warn(format!(
                "ignoring the tuning cache {}: {why}; the kernels' rules run (`mmgcn tune` \
                 writes a new one)",
                path.display()
            ));
            return;
        }
        CacheRead::Entries(e, malformed) => (e, malformed),
    };
    let me = identity(ctx);
    let (mut driver, mut kernels, mut unknown) = (0, 0, malformed);
    for e in &entries {
        match judge(ctx, &me, e) {
            None => {}
            Some(Ok(())) => ctx.tuned().insert(
                e.key.clone(),
                TunedChoice {
                    candidate: e.candidate.clone(),
                    source: ChoiceSource::Cache,
                    seconds: e.seconds,
                    default_seconds: e.default_seconds,
                },
            ),
            Some(Err(Refusal::Driver)) => driver += 1,
            Some(Err(Refusal::Kernels)) => kernels += 1,
            Some(Err(Refusal::Unknown)) => unknown += 1,
        }
    }
    let ignored: Vec<String> = [
        (driver, "measured on another driver version"),
        (kernels, "measured on other kernel sources"),
        (unknown, "malformed or naming no known choice"),
    ]
    .iter()
    .filter(|(n, _)| *n > 0)
    .map(|(n, why)| format!("{n} {why}"))
    .collect();
    if !ignored.is_empty() {
        ctx.tuned().warn(format!(
            "ignoring entries of the tuning cache {} for {}: {}; their rules run until \
             `mmgcn tune` measures them again",
            path.display(),
            me.adapter,
            ignored.join(", ")
        ));
    }
}
