//! `slcf fw-run`: run the firmware in QEMU on real frames and compare with the host engine.
//!
//! Prints one line per frame (instructions of the inference step from `-icount shift=0`,
//! instructions per MAC, stack and arena high-water, label CRCs) and ends with
//! `bit-identical: K/N frames`; the exit status is non-zero unless K = N.

use std::path::PathBuf;
use std::time::Duration;

use crate::fw::qemu::{self, Target};
use crate::fw::session::{self, Options};

/// Arguments of `slcf fw-run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The emulated target: a53 (Cortex-A53, SLCF-S) or m7 (Cortex-M7, SLCF-T).
    #[arg(long, value_enum)]
    pub target: Target,
    /// Dataset root (holding `dataset/sequences`).
    #[arg(long)]
    pub data: PathBuf,
    /// Sequence, e.g. 00.
    #[arg(long)]
    pub seq: String,
    /// Number of consecutive frames.
    #[arg(long, default_value_t = 3)]
    pub frames: u32,
    /// First frame.
    #[arg(long, default_value_t = 0)]
    pub start: u32,
    /// int8 model of the target's configuration (without it both sides run the fake inference).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Firmware ELF (default: `$SLCF_FW_ELF_A53` / `_M7`, else the cargo target folder).
    #[arg(long)]
    pub elf: Option<PathBuf>,
    /// Build the firmware with cargo first.
    #[arg(long)]
    pub build: bool,
    /// Send the raw LiDAR points (projected on the target) instead of the sparse depth.
    #[arg(long)]
    pub points: bool,
    /// Send five broken frames before the second frame; each must be answered with its error.
    #[arg(long)]
    pub inject_bad: bool,
    /// Emulator time limit in seconds.
    #[arg(long, default_value_t = 1800)]
    pub timeout: u64,
    /// Keep the working files (frames.bin, answers.bin, defmt.bin, qemu.log) in this folder.
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// Print the decoded defmt log.
    #[arg(long)]
    pub log: bool,
}

/// Runs `slcf fw-run`.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    if a.build {
        qemu::build(a.target)?;
    }
    let o = Options {
        target: a.target,
        data: a.data,
        seq: a.seq,
        start: a.start,
        frames: a.frames,
        model: a.model,
        elf: a.elf,
        points: a.points,
        inject_bad: a.inject_bad,
        timeout: Duration::from_secs(a.timeout),
        keep: a.keep,
    };
    let r = session::run(&o)?;
    let cfg = a.target.config();
    println!(
        "target {} ({}), elf {}, model {}",
        r.target.name(),
        if o.model.is_some() {
            "int8 engine"
        } else {
            "fake inference"
        },
        r.elf.display(),
        o.model
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "-".into()),
    );
    println!(
        "ready: image {}x{}, {} labels, arena {} B, model {} B; {:.3} GMAC/frame; qemu {:.1} s",
        r.ready.img_w,
        r.ready.img_h,
        r.ready.n_labels,
        r.ready.arena_len,
        r.ready.model_len,
        cfg.frame_macs() as f64 / 1e9,
        r.wall_s
    );
    println!("frame  instructions  instr/MAC  stack_B  arena_B  crc_fw    crc_host  identical");
    for f in &r.frames {
        println!(
            "{:>5}  {:>12}  {:>9.3}  {:>7}  {:>7}  {:08x}  {:08x}  {}",
            f.frame,
            f.instructions,
            f.instr_per_mac,
            f.stack_high_water,
            f.arena_high_water,
            f.crc,
            f.host_crc,
            if f.identical {
                "yes".to_string()
            } else {
                format!("no ({} voxels differ)", f.differing)
            }
        );
    }
    println!(
        "(instructions: {:?} counter, resolution {}, exact under -icount shift=0)",
        r.frames.first().map(|f| f.unit),
        r.frames.first().map(|f| f.resolution).unwrap_or(0)
    );
    for (k, f) in &r.rejected {
        println!("rejected as expected: {k:?} (frame {f:?})");
    }
    println!(
        "bye: {} ok, {} rejected, stack high-water {} B",
        r.bye.frames_ok, r.bye.frames_rejected, r.bye.stack_high_water
    );
    if let Some(log) = &r.defmt_log {
        print_profile(&cfg, log);
    }
    match &r.defmt_log {
        Some(log) if a.log => println!("defmt log:\n{log}"),
        Some(log) => println!(
            "defmt log: {} lines (--log prints them)",
            log.lines().count()
        ),
        None => {
            println!("defmt log: not decoded (defmt-print not installed; see firmware-sim/ci.sh)")
        }
    }
    let k = r.identical();
    let n = r.frames.len();
    println!("bit-identical: {k}/{n} frames");
    if k != n || n == 0 {
        return Err(format!("only {k} of {n} frames are bit-identical to the host engine").into());
    }
    Ok(())
}

/// The per-stage table of the firmware's `stage NAME: N ticks` log lines (medians over frames).
fn print_profile(cfg: &slcf_core::config::Config, log: &str) {
    let stages = crate::fw::profile::parse(log);
    if stages.is_empty() {
        return;
    }
    let total: u64 = stages.iter().map(|s| s.median()).sum();
    println!("per stage (median over frames; instructions under -icount shift=0):");
    println!("stage            instructions  share     MMAC  instr/MAC");
    for s in &stages {
        let (t, macs) = (s.median(), s.macs(cfg));
        let per_mac = if macs > 0 {
            format!("{:>9.3}", t as f64 / macs as f64)
        } else {
            format!("{:>9}", "-")
        };
        println!(
            "{:<15}  {:>12}  {:>5.1}%  {:>7.1}  {per_mac}",
            s.name,
            t,
            100.0 * t as f64 / total.max(1) as f64,
            macs as f64 / 1e6
        );
    }
    let conv: u64 = stages
        .iter()
        .filter(|s| s.macs(cfg) > 0)
        .map(|s| s.median())
        .sum();
    println!(
        "sum {total} (convs {conv}: {:.3} instr/MAC over their {:.3} GMAC; other stages {})",
        conv as f64 / cfg.frame_macs().max(1) as f64,
        cfg.frame_macs() as f64 / 1e9,
        total - conv
    );
}
