//! The emulated boards: which firmware runs where, how to build and find it, how to run it.
//!
//! Both run with `-icount shift=0`: QEMU advances its virtual clock by exactly 1 ns per
//! guest instruction, so the firmware's counters (the A53's PMU cycle counter, the M7's
//! 25 MHz timer) count instructions, deterministically, independent of the host's load.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use slcf_core::config::{Config, SLCF_S, SLCF_T};

use super::FwError;

/// An emulated target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// Cortex-A53 on QEMU `virt` (aarch64-unknown-none), SLCF-S int8.
    A53,
    /// Cortex-M7 on QEMU `mps2-an500` (thumbv7em-none-eabihf), SLCF-T int8.
    M7,
}

/// The cargo `--config` of the A53 firmware build: unaligned loads allowed (see
/// [`Target::build_args`]).
pub const A53_ALIGN_CONFIG: &str =
    r#"target.aarch64-unknown-none.rustflags=["-C","target-feature=-strict-align"]"#;

impl Target {
    /// Short name ("a53", "m7").
    pub fn name(self) -> &'static str {
        match self {
            Target::A53 => "a53",
            Target::M7 => "m7",
        }
    }

    /// The network configuration this firmware runs.
    pub fn config(self) -> Config {
        match self {
            Target::A53 => SLCF_S,
            Target::M7 => SLCF_T,
        }
    }

    /// Rust target triple.
    pub fn triple(self) -> &'static str {
        match self {
            Target::A53 => "aarch64-unknown-none",
            Target::M7 => "thumbv7em-none-eabihf",
        }
    }

    /// Firmware binary name (and the cargo feature that enables it).
    pub fn bin(self) -> &'static str {
        match self {
            Target::A53 => "fw-a53",
            Target::M7 => "fw-m7",
        }
    }

    /// The emulator program.
    pub fn qemu(self) -> &'static str {
        match self {
            Target::A53 => "qemu-system-aarch64",
            Target::M7 => "qemu-system-arm",
        }
    }

    /// The emulator arguments before `-kernel ELF` (docs/conventions.md "Emulated targets").
    pub fn qemu_args(self) -> &'static [&'static str] {
        match self {
            Target::A53 => &[
                "-M",
                "virt",
                "-cpu",
                "cortex-a53",
                "-m",
                "512M",
                "-nographic",
                "-nic",
                "none",
                "-semihosting-config",
                "enable=on,target=native",
                "-icount",
                "shift=0",
            ],
            Target::M7 => &[
                "-M",
                "mps2-an500",
                "-cpu",
                "cortex-m7",
                "-m",
                "16M",
                "-nographic",
                "-semihosting-config",
                "enable=on,target=native",
                "-icount",
                "shift=0",
            ],
        }
    }

    /// The cargo arguments that build the firmware.
    ///
    /// The A53 build turns off `aarch64-unknown-none`'s default `+strict-align`
    /// ([`A53_ALIGN_CONFIG`]): the firmware runs Rust code only with the MMU on, RAM mapped
    /// as Normal memory and `SCTLR_EL1.A` clear (`firmware-sim/src/bin/fw_a53.rs`), where
    /// unaligned loads are legal, and under strict alignment LLVM splits every possibly
    /// unaligned vector load (the depth completion's morphology, GDP) into single bytes:
    /// 270 M instead of 44 M instructions for the depth prior of a frame. rustc warns that
    /// `strict-align` is not a feature it knows; the library builds keep the target default.
    pub fn build_args(self) -> Vec<String> {
        let feature = match self {
            Target::A53 => "a53",
            Target::M7 => "m7",
        };
        let mut v: Vec<String> = [
            "build",
            "-p",
            "slcf-firmware",
            "--bin",
            self.bin(),
            "--features",
            feature,
            "--target",
            self.triple(),
            "--release",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if self == Target::A53 {
            v.extend(["--config".to_string(), A53_ALIGN_CONFIG.to_string()]);
        }
        v
    }

    /// Environment variable that may name the ELF explicitly.
    pub fn elf_env(self) -> &'static str {
        match self {
            Target::A53 => "SLCF_FW_ELF_A53",
            Target::M7 => "SLCF_FW_ELF_M7",
        }
    }
}

/// The workspace root (where `cargo build` of the firmware runs).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Candidate ELF paths: `$SLCF_FW_ELF_*`, then `<target dir>/<triple>/release/<bin>` for
/// `$CARGO_TARGET_DIR` and the workspace's `target/`.
pub fn elf_candidates(t: Target) -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Some(p) = std::env::var_os(t.elf_env()) {
        v.push(PathBuf::from(p));
    }
    let mut dirs = Vec::new();
    if let Some(d) = std::env::var_os("CARGO_TARGET_DIR") {
        dirs.push(PathBuf::from(d));
    }
    dirs.push(workspace_root().join("target"));
    for d in dirs {
        v.push(d.join(t.triple()).join("release").join(t.bin()));
    }
    v
}

/// The first existing candidate ELF, or an error listing where it looked.
pub fn find_elf(t: Target) -> Result<PathBuf, FwError> {
    let c = elf_candidates(t);
    c.iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| FwError::ElfNotFound {
            target: t.name(),
            searched: c
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            build: format!("cargo {}", t.build_args().join(" ")),
        })
}

/// Builds the firmware with cargo (in the workspace, honouring `$CARGO_TARGET_DIR`).
pub fn build(t: Target) -> Result<(), FwError> {
    let args = t.build_args();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(&cargo)
        .args(&args)
        .current_dir(workspace_root())
        .status()
        .map_err(|source| FwError::Io {
            path: PathBuf::from(&cargo),
            source,
        })?;
    if !status.success() {
        return Err(FwError::Build {
            command: format!("cargo {}", args.join(" ")),
            status: status.to_string(),
        });
    }
    Ok(())
}

/// True when the emulator for `t` can be started (`--version` succeeds).
pub fn available(t: Target) -> bool {
    Command::new(t.qemu())
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// What a QEMU run left.
#[derive(Debug)]
pub struct QemuRun {
    /// The exit status (`None`: killed by a signal).
    pub status: Option<i32>,
    /// QEMU's stdout and stderr (semihosting console included).
    pub output: String,
    /// Wall-clock seconds.
    pub wall_s: f64,
}

fn tail(s: &str, n: usize) -> String {
    let start = s.len().saturating_sub(n);
    let mut i = start;
    while !s.is_char_boundary(i) {
        i += 1;
    }
    s[i..].trim().to_string()
}

/// Runs the firmware `elf` for `t` in `workdir` (its semihosting files are relative to it),
/// killing it after `timeout`.
pub fn run(t: Target, elf: &Path, workdir: &Path, timeout: Duration) -> Result<QemuRun, FwError> {
    let elf = elf.canonicalize().map_err(|source| FwError::Io {
        path: elf.to_path_buf(),
        source,
    })?;
    let log = workdir.join("qemu.log");
    let log_file = std::fs::File::create(&log).map_err(|source| FwError::Io {
        path: log.clone(),
        source,
    })?;
    let log_err = log_file.try_clone().map_err(|source| FwError::Io {
        path: log.clone(),
        source,
    })?;
    let start = Instant::now();
    let mut child = Command::new(t.qemu())
        .args(t.qemu_args())
        .arg("-kernel")
        .arg(&elf)
        .current_dir(workdir)
        .stdin(Stdio::null())
        .stdout(log_file)
        .stderr(log_err)
        .spawn()
        .map_err(|source| FwError::Io {
            path: PathBuf::from(t.qemu()),
            source,
        })?;
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if start.elapsed() > timeout => {
                let _ = child.kill();
                let _ = child.wait();
                let out = std::fs::read_to_string(&log).unwrap_or_default();
                return Err(FwError::Timeout {
                    program: t.qemu().into(),
                    secs: timeout.as_secs(),
                    tail: tail(&out, 400),
                });
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(source) => {
                return Err(FwError::Io {
                    path: PathBuf::from(t.qemu()),
                    source,
                })
            }
        }
    };
    let output = std::fs::read_to_string(&log).unwrap_or_default();
    Ok(QemuRun {
        status: status.code(),
        output,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// Decodes a defmt log with `defmt-print -e ELF` (on `$PATH` or in `~/.cargo/bin`); `None`
/// when defmt-print is not installed.
pub fn decode_defmt(elf: &Path, log: &Path) -> Result<Option<String>, FwError> {
    let mut cands = vec![PathBuf::from("defmt-print")];
    if let Some(h) = std::env::var_os("HOME") {
        cands.push(PathBuf::from(h).join(".cargo/bin/defmt-print"));
    }
    let input = std::fs::File::open(log).map_err(|source| FwError::Io {
        path: log.to_path_buf(),
        source,
    })?;
    for prog in cands {
        let child = Command::new(&prog)
            .arg("-e")
            .arg(elf)
            .stdin(input.try_clone().map_err(|source| FwError::Io {
                path: log.to_path_buf(),
                source,
            })?)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn();
        let Ok(mut child) = child else { continue };
        let mut out = String::new();
        if let Some(mut so) = child.stdout.take() {
            let _ = so.read_to_string(&mut out);
        }
        let mut err = String::new();
        if let Some(mut se) = child.stderr.take() {
            let _ = se.read_to_string(&mut err);
        }
        let _ = child.wait();
        out.push_str(&err);
        return Ok(Some(out));
    }
    Ok(None)
}
