//! Every pipeline the three models create, compiled into real AMD machine code by Mesa RADV's
//! compiler over the no-op DRM shim (`benches/gpu/isa.sh`; no GPU needed): none of the tiled
//! family or the shared kernels spills registers or uses scratch on an RDNA3 (navi31) or a
//! GCN (vega10) target, the coop family's kernels hold AMD's matrix instructions on the RDNA3
//! one, and every pipeline the models created has its statistics in the
//! table (as many labelled pipelines as the contexts report creating, each followed by its
//! statistics). `.ci/run` fetches the packages (`isa.sh --fetch`); outside CI the test skips
//! when they cannot be had. The device opens at an H100's limits (`--limits h100`), so every
//! pipeline also passes wgpu's validation against them.

use std::path::Path;
use std::process::Command;

#[test]
fn no_gpu_pipeline_spills_and_none_is_missed() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ci = std::env::var("CI").is_ok_and(|v| v == "true" || v == "1");
    let radv_dir = std::env::var("RADV_DIR")
        .unwrap_or_else(|_| root.join("target/radv").display().to_string());
    let logs = std::env::temp_dir().join(format!("mmgcn-isa-{}", std::process::id()));
    let json = logs.join("rows.json");
    let out = Command::new("bash")
        .arg(root.join("benches/gpu/isa.sh"))
        .args(["navi31", "vega10"])
        .current_dir(root)
        .env("RADV_DIR", &radv_dir)
        .env("MMGCN_BIN", env!("CARGO_BIN_EXE_mmgcn"))
        .env("N", "1,8")
        .env("LOGS", &logs)
        // Every pipeline also passes wgpu's validation at an H100's limits.
        .env("LIMITS", "h100")
        .env("JSON", &json)
        .output()
        .expect("bash runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if out.status.code() == Some(2) && !ci && stderr.contains("isa.sh:") {
        eprintln!("skipping: {stderr}");
        return;
    }
    assert_eq!(
        out.status.code(),
        Some(0),
        "isa.sh failed:\n{stdout}\n{stderr}"
    );
    // What the contexts say they created, against what the logs labelled, per target.
    for target in ["navi31", "vega10"] {
        let created: usize = stdout
            .lines()
            .filter(|l| {
                l.contains(&format!("RADV {}", target.to_uppercase())) && l.ends_with(" pipelines")
            })
            .map(|l| {
                l.rsplit(": ")
                    .next()
                    .unwrap()
                    .trim_end_matches(" pipelines")
                    .parse::<usize>()
                    .unwrap()
            })
            .sum();
        let log = std::fs::read_to_string(logs.join(format!("{target}.log"))).unwrap();
        let labelled = log
            .lines()
            .filter(|l| l.starts_with("mmgcn-pipeline "))
            .count();
        assert!(created > 0, "{target}: no pipeline created:\n{stdout}");
        assert_eq!(
            created, labelled,
            "{target}: every created pipeline labelled"
        );
    }
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(
        doc["problems"].as_array().unwrap().is_empty(),
        "{}",
        doc["problems"]
    );
    let rows = doc["rows"].as_array().unwrap();
    for r in rows
        .iter()
        .filter(|r| !r["kernel"].as_str().unwrap().starts_with("blocked/"))
    {
        for k in ["vgpr_spills", "sgpr_spills", "scratch"] {
            assert_eq!(r[k], 0, "{r}");
        }
    }
    // The tiled family's own kernels are there, on both targets.
    for target in ["navi31", "vega10"] {
        for kernel in [
            "tiled/pointwise_conv",
            "tiled/conv3d_vec4",
            "tiled/ctr_aggregate",
        ] {
            assert!(
                rows.iter()
                    .any(|r| r["target"] == target && r["kernel"] == kernel),
                "{target}: {kernel} compiled"
            );
        }
    }
    // The coop family compiles where the target reports cooperative matrices (RDNA3), every
    // kernel of it into AMD's matrix instructions; vega10 (GCN5) has none and skips it.
    for kernel in ["coop/pointwise_conv", "coop/temporal_conv", "coop/conv3d"] {
        let compiled: Vec<_> = rows
            .iter()
            .filter(|r| r["target"] == "navi31" && r["kernel"] == kernel)
            .collect();
        assert!(!compiled.is_empty(), "navi31: {kernel} compiled");
        for r in compiled {
            assert!(
                r["wmma"].as_u64().unwrap_or(0) > 0,
                "{r}: v_wmma instructions"
            );
        }
        assert!(
            !rows
                .iter()
                .any(|r| r["target"] == "vega10" && r["kernel"] == kernel),
            "vega10 has no cooperative matrices: {kernel} is not compiled there"
        );
    }
    std::fs::remove_dir_all(&logs).ok();
}
