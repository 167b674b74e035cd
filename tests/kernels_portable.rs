//! Every kernel in `kernels/` translates through naga (the translator wgpu uses) to each
//! shading language a wgpu backend feeds its driver: SPIR-V (Vulkan), MSL (Metal), HLSL
//! (DX12) and GLSL (GL, compute: desktop 4.30 and ES 3.10). A kernel that validates but does
//! not translate fails here, on any machine, before a Metal or DX12 user finds it. Override
//! constants take their defaults (the pipelines override only sizes and flags). Each kernel's
//! f16 build (`--precision f16`) goes to the languages whose wgpu backends offer SHADER_F16:
//! SPIR-V, MSL and HLSL at shader model 6.2 (wgpu's GL backend has no f16; asking for it there
//! is refused when the context opens). The coop family's kernels need f16 in every build, so
//! they go where f16 builds go; its real kernels to where wgpu 31 offers cooperative matrices:
//! Vulkan (`VK_KHR_cooperative_matrix`, SPIR-V) for both fragment sizes, Metal (simdgroup
//! matrices, MSL 2.3) for the 8 x 8 ones, the only size Metal has.

mod common;

use common::{family_capabilities, kernel_files, kernel_name};
use std::fs;
use std::path::Path;

use mmgcn::device::Precision;
use naga::back::{glsl, hlsl, msl, pipeline_constants, spv};
use naga::valid::{Capabilities, ModuleInfo, ValidationFlags, Validator};
use naga::{Module, ShaderStage};

/// The kernel parsed, validated and with its override constants at their defaults.
fn load(path: &Path) -> (Module, ModuleInfo) {
    load_as(path, Precision::F32)
}

/// [`load`] of the kernel as `precision` compiles it.
fn load_as(path: &Path, precision: Precision) -> (Module, ModuleInfo) {
    let file = fs::read_to_string(path).unwrap();
    let source = precision
        .specialise(&path.display().to_string(), &file)
        .unwrap();
    let capabilities = family_capabilities(path)
        | match precision {
            Precision::F32 => Capabilities::empty(),
            Precision::F16 => Capabilities::SHADER_FLOAT16,
        };
    let module = naga::front::wgsl::parse_str(&source)
        .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&source)));
    let info = Validator::new(ValidationFlags::all(), capabilities)
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&source)));
    let (module, info) = pipeline_constants::process_overrides(
        &module,
        &info,
        None,
        &naga::back::PipelineConstants::default(),
    )
    .unwrap_or_else(|e| panic!("{}: overrides: {e}", path.display()));
    (module.into_owned(), info.into_owned())
}

fn spirv(module: &Module, info: &ModuleInfo) -> Result<(), String> {
    spv::write_vec(module, info, &spv::Options::default(), None)
        .map(|words| assert!(words.len() > 5))
        .map_err(|e| e.to_string())
}

fn metal(module: &Module, info: &ModuleInfo) -> Result<(), String> {
    metal_at(module, info, (2, 1))
}

fn metal_at(module: &Module, info: &ModuleInfo, lang_version: (u8, u8)) -> Result<(), String> {
    let options = msl::Options {
        lang_version,
        ..msl::Options::default()
    };
    msl::write_string(module, info, &options, &msl::PipelineOptions::default())
        .map(|(text, _)| assert!(text.contains("kernel")))
        .map_err(|e| e.to_string())
}

fn hlsl(module: &Module, info: &ModuleInfo, shader_model: hlsl::ShaderModel) -> Result<(), String> {
    let options = hlsl::Options {
        shader_model,
        fake_missing_bindings: true,
        ..hlsl::Options::default()
    };
    let mut text = String::new();
    hlsl::Writer::new(&mut text, &options, &hlsl::PipelineOptions::default())
        .write(module, info, None)
        .map(|_| assert!(text.contains("numthreads")))
        .map_err(|e| e.to_string())
}

fn gl(module: &Module, info: &ModuleInfo, version: glsl::Version) -> Result<(), String> {
    for ep in &module.entry_points {
        assert_eq!(
            ep.stage,
            ShaderStage::Compute,
            "{}: kernels are compute",
            ep.name
        );
        let options = glsl::Options {
            version,
            ..glsl::Options::default()
        };
        let pipeline = glsl::PipelineOptions {
            shader_stage: ShaderStage::Compute,
            entry_point: ep.name.clone(),
            multiview: None,
        };
        let mut text = String::new();
        let mut w = glsl::Writer::new(
            &mut text,
            module,
            info,
            &options,
            &pipeline,
            naga::proc::BoundsCheckPolicies::default(),
        )
        .map_err(|e| format!("{}: {e}", ep.name))?;
        w.write().map_err(|e| format!("{}: {e}", ep.name))?;
        assert!(text.contains("local_size_x"));
    }
    Ok(())
}

/// Where a kernel's family can run: every language (no requirement), the f16 ones (the coop
/// twins), SPIR-V (the real coop kernels) and MSL 2.3 (the 8 x 8 ones).
enum Reach {
    Everywhere,
    F16Languages,
    SpirV { metal: bool },
}

fn reach(path: &Path) -> Reach {
    let needs = family_capabilities(path);
    if needs.contains(Capabilities::COOPERATIVE_MATRIX) {
        Reach::SpirV {
            metal: kernel_name(path).ends_with("_8x8.wgsl"),
        }
    } else if needs.contains(Capabilities::SHADER_FLOAT16) {
        Reach::F16Languages
    } else {
        Reach::Everywhere
    }
}

#[test]
fn coop_kernels_translate_where_their_family_runs() {
    let mut failures = Vec::new();
    let (mut real, mut on_metal) = (0, 0);
    for path in kernel_files() {
        let Reach::SpirV { metal } = reach(&path) else {
            continue;
        };
        real += 1;
        on_metal += metal as usize;
        for precision in [Precision::F32, Precision::F16] {
            let (module, info) = load_as(&path, precision);
            let name = kernel_name(&path);
            if let Err(e) = spirv(&module, &info) {
                failures.push(format!("{name} ({precision}) -> SPIR-V: {e}"));
            }
            if metal && let Err(e) = metal_at(&module, &info, (2, 3)) {
                failures.push(format!("{name} ({precision}) -> MSL 2.3: {e}"));
            }
        }
    }
    assert!(
        real >= 6 && on_metal >= 3,
        "expected both sizes of the coop family's kernels, found {real} ({on_metal} 8 x 8)"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_kernel_translates_to_spirv_msl_hlsl_and_glsl() {
    let files = kernel_files();
    let mut failures = Vec::new();
    for path in files
        .iter()
        .filter(|p| matches!(reach(p), Reach::Everywhere))
    {
        let (module, info) = load(path);
        assert!(
            !module.entry_points.is_empty(),
            "{}: no entry point",
            path.display()
        );
        let targets: [(&str, Result<(), String>); 5] = [
            ("SPIR-V", spirv(&module, &info)),
            ("MSL 2.1", metal(&module, &info)),
            ("HLSL SM 5.1", hlsl(&module, &info, hlsl::ShaderModel::V5_1)),
            ("GLSL 430", gl(&module, &info, glsl::Version::Desktop(430))),
            (
                "GLSL ES 310",
                gl(
                    &module,
                    &info,
                    glsl::Version::Embedded {
                        version: 310,
                        is_webgl: false,
                    },
                ),
            ),
        ];
        for (target, result) in targets {
            if let Err(e) = result {
                failures.push(format!("{} -> {target}: {e}", path.display()));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_kernel_in_f16_translates_to_spirv_msl_and_hlsl() {
    let mut failures = Vec::new();
    for path in kernel_files()
        .iter()
        .filter(|p| !matches!(reach(p), Reach::SpirV { .. }))
    {
        let (module, info) = load_as(path, Precision::F16);
        let targets: [(&str, Result<(), String>); 3] = [
            ("SPIR-V", spirv(&module, &info)),
            ("MSL 2.1", metal(&module, &info)),
            ("HLSL SM 6.2", hlsl(&module, &info, hlsl::ShaderModel::V6_2)),
        ];
        for (target, result) in targets {
            if let Err(e) = result {
                failures.push(format!("{} (f16) -> {target}: {e}", path.display()));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
