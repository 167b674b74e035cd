//! include/mmgcn.h is cbindgen's output for src/lib.rs: regenerated here and compared, so a
//! change to the ABI that forgets the header fails. `MMGCN_BLESS=1` rewrites the header.

use std::path::Path;

#[test]
fn committed_header_is_cbindgens_output() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    // One source file, parsed alone: no `cargo metadata`, which would wait on the build lock.
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(dir.join("src/lib.rs"))
        .generate()
        .expect("cbindgen generates the header");
    let mut fresh = Vec::new();
    bindings.write(&mut fresh);
    let fresh = String::from_utf8(fresh).expect("UTF-8 header");
    let path = dir.join("include/mmgcn.h");
    if std::env::var_os("MMGCN_BLESS").is_some() {
        std::fs::write(&path, &fresh).expect("write include/mmgcn.h");
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    if committed != fresh {
        let line = committed
            .lines()
            .zip(fresh.lines())
            .position(|(a, b)| a != b)
            .unwrap_or_else(|| committed.lines().count().min(fresh.lines().count()));
        panic!(
            "capi/include/mmgcn.h differs from cbindgen's output for src/lib.rs (first at line \
             {}: committed {:?}, generated {:?}); run MMGCN_BLESS=1 cargo test -p mmgcn-capi \
             --test header and commit the header",
            line + 1,
            committed.lines().nth(line).unwrap_or("<end>"),
            fresh.lines().nth(line).unwrap_or("<end>"),
        );
    }
}
