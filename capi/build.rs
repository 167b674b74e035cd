//! The shared library's soname, so that programs linked against libmmgcn.so find the file
//! capi/install.sh installs (libmmgcn.so.MAJOR.MINOR while the major version is 0, as Cargo
//! treats a 0.x minor release as breaking).
fn main() {
    let major = env!("CARGO_PKG_VERSION_MAJOR");
    let minor = env!("CARGO_PKG_VERSION_MINOR");
    let abi = if major == "0" {
        format!("{major}.{minor}")
    } else {
        major.to_string()
    };
    match std::env::var("CARGO_CFG_TARGET_OS").as_deref() {
        Ok("linux") | Ok("freebsd") | Ok("android") => {
            println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libmmgcn.so.{abi}");
        }
        Ok("macos") => {
            println!("cargo:rustc-cdylib-link-arg=-Wl,-install_name,@rpath/libmmgcn.{abi}.dylib");
        }
        _ => {}
    }
    println!("cargo:rerun-if-changed=build.rs");
}
