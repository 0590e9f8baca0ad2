//! Build script of slcf-firmware: linker scripts for the two firmware binaries, only when
//! building for their targets (host builds get nothing, so `cargo test --workspace` is unaffected).
//!
//! - `aarch64-unknown-none`: `link/a53.ld` (our own script: QEMU virt RAM at 0x4000_0000), for
//!   `fw-a53` and the kernel check `kernels-a53`.
//! - `thumbv7em-none-eabihf`: cortex-m-rt's `link.x`, which includes `memory.x` (copied here
//!   from `link/m7-memory.x` into OUT_DIR, on the linker search path).
//!
//! Both also get defmt's `defmt.x`.

use std::env;
use std::fs;
use std::path::PathBuf;

fn main() {
    let target = env::var("TARGET").unwrap_or_default();
    let dir = PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let out = PathBuf::from(env::var("OUT_DIR").unwrap_or_default());
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=link/a53.ld");
    println!("cargo:rerun-if-changed=link/m7-memory.x");
    match target.as_str() {
        "aarch64-unknown-none" => {
            let ld = dir.join("link/a53.ld");
            println!("cargo:rustc-link-arg-bin=fw-a53=-T{}", ld.display());
            println!("cargo:rustc-link-arg-bin=fw-a53=-Tdefmt.x");
            // The on-target kernel check (same board, same script).
            println!("cargo:rustc-link-arg-bin=kernels-a53=-T{}", ld.display());
            println!("cargo:rustc-link-arg-bin=kernels-a53=-Tdefmt.x");
        }
        "thumbv7em-none-eabihf" => {
            let mem = fs::read(dir.join("link/m7-memory.x")).unwrap_or_default();
            if fs::write(out.join("memory.x"), mem).is_err() {
                println!("cargo:warning=cannot write memory.x to {}", out.display());
            }
            println!("cargo:rustc-link-search={}", out.display());
            println!("cargo:rustc-link-arg-bin=fw-m7=-Tlink.x");
            println!("cargo:rustc-link-arg-bin=fw-m7=-Tdefmt.x");
            println!("cargo:rustc-link-arg-bin=kernels-m7=-Tlink.x");
            println!("cargo:rustc-link-arg-bin=kernels-m7=-Tdefmt.x");
        }
        _ => {}
    }
}
