//! `slcf budget`: the engine's memory plan for a configuration (buffers, sizes, offsets,
//! lifetimes), ending with the line `arena_bytes: N` that the budget tests and firmware read.
use std::fmt::Write as _;

use slcf_core::config::{Config, Precision, SLCF_S, SLCF_T};
use slcf_core::plan::{Plan, PlanError};

/// A named built-in configuration.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigName {
    /// SLCF-S, the default configuration (L1 = 1:2, full-resolution crop).
    SlcfS,
    /// SLCF-T, the Cortex-M7 configuration (L1 = 1:4, half channels, half-resolution image).
    SlcfT,
}

impl ConfigName {
    /// The configuration (int8, as shipped) and its CLI name.
    pub fn config(self) -> (Config, &'static str) {
        match self {
            ConfigName::SlcfS => (SLCF_S, "slcf-s"),
            ConfigName::SlcfT => (SLCF_T, "slcf-t"),
        }
    }
}

/// Numeric precision on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum PrecisionArg {
    /// int8 weights and activations (1 byte per activation).
    Int8,
    /// f32 (4 bytes per activation).
    F32,
    /// f16 weights, f32 activations rounded to f16 (4 bytes per activation).
    F16,
}

impl From<PrecisionArg> for Precision {
    fn from(p: PrecisionArg) -> Precision {
        match p {
            PrecisionArg::Int8 => Precision::Int8,
            PrecisionArg::F32 => Precision::F32,
            PrecisionArg::F16 => Precision::F16,
        }
    }
}

/// Arguments of `slcf budget`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Configuration to plan.
    #[arg(long, value_enum)]
    pub config: ConfigName,
    /// Precision of the engine (default: int8, the shipped precision).
    #[arg(long, value_enum, default_value = "int8")]
    pub precision: PrecisionArg,
}

fn precision_name(p: Precision) -> &'static str {
    match p {
        Precision::Int8 => "int8",
        Precision::F32 => "f32",
        Precision::F16 => "f16",
    }
}

/// Renders the plan of `cfg` as a table; the last line is `arena_bytes: N`.
pub fn render(cfg: &Config, name: &str) -> Result<String, PlanError> {
    let plan = Plan::try_new(cfg)?;
    let l1 = cfg.grid(0);
    let img = cfg.image();
    let mut s = String::new();
    // Writing to a String cannot fail; the results are ignored deliberately.
    let _ = writeln!(
        s,
        "plan of {name} {} (L1 {}x{}x{}, image {}x{}); offsets from the 64-aligned arena start",
        precision_name(cfg.precision),
        l1.x,
        l1.y,
        l1.z,
        img.w,
        img.h
    );
    let _ = writeln!(
        s,
        "{:<10} {:>12} {:>12} {:>12}  lifetime",
        "buffer", "bytes", "offset", "end"
    );
    for b in plan.buffers() {
        let life = if b.id.is_persistent() {
            "persistent".to_string()
        } else {
            format!("{}..{}", b.first.name(), b.last.name())
        };
        let _ = writeln!(
            s,
            "{:<10} {:>12} {:>12} {:>12}  {life}",
            b.id.name(),
            b.size,
            b.offset,
            b.offset + b.size
        );
    }
    let sum: usize = plan.buffers().iter().map(|b| b.size).sum();
    let _ = writeln!(s, "sum_of_buffers: {sum}");
    let _ = writeln!(s, "peak_live_bytes: {}", plan.peak_live());
    let _ = writeln!(s, "used_bytes: {}", plan.used_len());
    let _ = write!(s, "arena_bytes: {}", plan.arena_len());
    Ok(s)
}

/// The configuration the arguments select (the named one at the chosen precision).
pub fn selected_config(a: &Args) -> (Config, &'static str) {
    let (base, name) = a.config.config();
    (
        Config {
            precision: a.precision.into(),
            ..base
        },
        name,
    )
}

/// The text `slcf budget` prints for `a`.
pub fn render_args(a: &Args) -> Result<String, String> {
    let (cfg, name) = selected_config(a);
    render(&cfg, name).map_err(|e| format!("{name}: {e}"))
}

/// Parses a whole command line (`["slcf", "budget", "--config", ...]`) and renders what
/// `slcf budget` would print: the CLI path in-process, for tests and tools.
pub fn render_argv<I, T>(argv: I) -> Result<String, String>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    use clap::Parser as _;
    match crate::cli::Cli::try_parse_from(argv)
        .map_err(|e| e.to_string())?
        .command
    {
        crate::cli::Command::Budget(a) => render_args(&a),
        other => Err(format!("not a budget command: {other:?}")),
    }
}

/// Prints the plan of the chosen configuration and precision.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    println!("{}", render_args(&a)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use slcf_core::plan::arena_len;

    #[test]
    fn last_line_is_the_arena_length() {
        for (c, n) in [(SLCF_S, "slcf-s"), (SLCF_T, "slcf-t")] {
            let t = render(&c, n).unwrap();
            let last = t.lines().last().unwrap();
            assert_eq!(last, format!("arena_bytes: {}", arena_len(&c)));
            assert_eq!(
                t.lines().filter(|l| l.starts_with("arena_bytes:")).count(),
                1
            );
            assert!(t.contains("H1a") && t.contains("DepthTmp") && t.contains("depth..depth"));
        }
    }

    #[test]
    fn bad_config_is_an_error() {
        let c = Config {
            l1_scale: 3,
            ..SLCF_S
        };
        assert_eq!(render(&c, "x"), Err(PlanError::BadConfig));
    }
}
