//! Every file in `kernels/` and its family folders parses and validates with naga (the front
//! end wgpu uses), so a broken shader fails `cargo test` even on a machine with no adapter.

mod common;

use common::{family_capabilities, kernel_files, kernel_name};
use std::fs;
use std::path::Path;

#[test]
fn every_kernel_parses_and_validates() {
    let files = kernel_files();
    let mut failures = Vec::new();
    for path in &files {
        let source = fs::read_to_string(path).unwrap();
        let module = match naga::front::wgsl::parse_str(&source) {
            Ok(m) => m,
            Err(e) => {
                failures.push(format!(
                    "{}: parse error:\n{}",
                    path.display(),
                    e.emit_to_string(&source)
                ));
                continue;
            }
        };
        // Only the capabilities every adapter has: kernels must run on lavapipe and WebGPU;
        // the coop family's, what that family asks of an adapter before it runs.
        let mut validator = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            family_capabilities(path),
        );
        if let Err(e) = validator.validate(&module) {
            failures.push(format!(
                "{}: validation error:\n{}",
                path.display(),
                e.emit_to_string(&source)
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

#[test]
fn every_kernel_documents_its_bindings_and_is_used() {
    let src_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut rust = String::new();
    let mut stack = vec![src_dir];
    while let Some(dir) = stack.pop() {
        for entry in fs::read_dir(dir).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == "rs") {
                rust.push_str(&fs::read_to_string(&p).unwrap());
            }
        }
    }
    for path in kernel_files() {
        let source = fs::read_to_string(&path).unwrap();
        let name = kernel_name(&path);
        assert!(
            source.starts_with("//"),
            "{name} must start with a comment giving each binding's layout"
        );
        // Each storage binding's name appears in the header comment as `name: (...)`.
        for line in source.lines().filter(|l| l.contains("var<storage")) {
            let var = line
                .rsplit("> ")
                .next()
                .unwrap()
                .split(':')
                .next()
                .unwrap()
                .trim();
            let header: String = source
                .lines()
                .take_while(|l| l.starts_with("//"))
                .collect::<Vec<_>>()
                .join("\n");
            assert!(
                header.contains(&format!("// {var}:")),
                "{name}: binding `{var}` has no layout line in the header"
            );
        }
        // `kernel!(tiled / conv3d)` loads kernels/tiled/conv3d.wgsl, `kernel!(add)`
        // kernels/shared/add.wgsl.
        let stem = name.trim_end_matches(".wgsl");
        let invocation = match stem.strip_prefix("shared/") {
            Some(shared) => format!("kernel!({shared}"),
            None => format!("kernel!({}", stem.replace('/', " / ")),
        };
        assert!(
            rust.contains(&format!("{invocation})")) || rust.contains(&format!("{invocation},")),
            "{name} is not loaded by any wrapper in src/ (no `{invocation})`)"
        );
    }
}

/// Every generated kernel is its generator's output: each generator reruns into a temporary
/// folder, every file it writes must equal the committed one, and every committed file that
/// says it is generated must come from its generator.
#[test]
fn generated_kernels_are_their_generators_output() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let generators = [
        ("tools/gen_blocked_kernels.py", root.join("kernels/blocked")),
        ("tools/gen_tiled_kernels.py", root.join("kernels/tiled")),
        ("tools/gen_coop_kernels.py", root.join("kernels/coop")),
    ];
    let scratch = std::env::temp_dir().join(format!("mmgcn_kernels_{}", std::process::id()));
    let mut made = Vec::new();
    for (i, (generator, committed)) in generators.iter().enumerate() {
        let out = scratch.join(i.to_string());
        let status = std::process::Command::new("python3")
            .arg(root.join(generator))
            .arg(&out)
            .status()
            .expect("python3 runs the kernel generators");
        assert!(status.success(), "{generator} failed");
        for entry in fs::read_dir(&out).unwrap().flatten() {
            let name = entry.file_name();
            let fresh = fs::read_to_string(entry.path()).unwrap();
            // The Rust copy of a generator's tile sizes lives beside the wrappers.
            let path = match Path::new(&name).extension().is_some_and(|e| e == "rs") {
                true => root.join("src/backend/gpu").join(&name),
                false => committed.join(&name),
            };
            let kept = fs::read_to_string(&path).unwrap_or_default();
            assert!(
                fresh == kept,
                "{} differs from {generator}'s output: edit the generator and rerun it",
                path.display()
            );
            assert!(
                kept.contains(&format!("Generated by {generator}")),
                "{}",
                path.display()
            );
            made.push(path);
        }
    }
    for path in kernel_files() {
        let says = fs::read_to_string(&path)
            .unwrap()
            .contains("Generated by tools/");
        assert!(
            !says || made.contains(&path),
            "{} says it is generated, but no generator wrote it",
            path.display()
        );
    }
    let _ = fs::remove_dir_all(scratch);
}
