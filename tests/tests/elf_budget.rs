//! Memory budgets of the firmware ELF files (firmware-sim/budgets.toml): code, RAM, stack and
//! (M7) PSRAM, measured from the section headers of the built release ELFs; and the arena the
//! firmware reserves (symbol `SLCF_ARENA`) equals `plan::arena_len` of its configuration.
//!
//! The ELFs are built on demand when absent. Without the rustup targets the test skips with a
//! printed (and, under `cargo xtask test`, summarised) reason, unless `CI=true`.
//! `SLCF_BUDGETS=path` checks another budget file (used to show the test failing when a budget
//! is below the measured figure).

use std::path::PathBuf;

use object::{Object, ObjectSection, ObjectSymbol, SectionFlags};
use slcf_host::fw::qemu::{self, Target};

fn budgets() -> toml::Table {
    let path = std::env::var_os("SLCF_BUDGETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../firmware-sim/budgets.toml")
        });
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse::<toml::Table>()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn budget(b: &toml::Table, target: &str, key: &str) -> u64 {
    let v = b
        .get(target)
        .and_then(|t| t.get(key))
        .and_then(|v| v.as_integer());
    u64::try_from(v.unwrap_or_else(|| panic!("budgets.toml: [{target}] {key} missing"))).unwrap()
}

fn elf(t: Target) -> Option<Vec<u8>> {
    let path = match qemu::find_elf(t) {
        Ok(p) => p,
        Err(_) => match qemu::build(t).and_then(|_| qemu::find_elf(t)) {
            Ok(p) => p,
            Err(e) => {
                slcf_tests::skip(&format!("cannot build {}: {e}", t.bin()));
                return None;
            }
        },
    };
    Some(std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
}

/// Sizes by budget class, from the allocated sections.
#[derive(Debug, Default)]
struct Measured {
    code: u64,
    ram_static: u64,
    stack_section: u64,
    psram: u64,
    arena: u64,
    stack_gap: u64,
}

fn measure(t: Target, bytes: &[u8]) -> Measured {
    let f = object::File::parse(bytes).unwrap();
    let mut m = Measured::default();
    for s in f.sections() {
        let alloc = match s.flags() {
            SectionFlags::Elf { sh_flags } => sh_flags & u64::from(object::elf::SHF_ALLOC) != 0,
            _ => false,
        };
        if !alloc {
            continue;
        }
        let name = s.name().unwrap();
        let size = s.size();
        match name {
            ".text" | ".rodata" | ".vector_table" => m.code += size,
            ".data" | ".bss" | ".uninit" => m.ram_static += size,
            ".stack" => m.stack_section += size,
            ".psram" => m.psram += size,
            ".got" | ".gnu.sgstubs" => assert_eq!(size, 0, "{name} must be empty"),
            other => panic!(
                "{}: unexpected allocated section {other} ({size} B)",
                t.bin()
            ),
        }
    }
    let sym = |n: &str| f.symbols().find(|s| s.name() == Ok(n));
    m.arena = sym("SLCF_ARENA")
        .unwrap_or_else(|| panic!("{}: no SLCF_ARENA symbol", t.bin()))
        .size();
    if t == Target::M7 {
        let top = sym("_stack_start").unwrap().address();
        let bottom = sym("_stack_end").unwrap().address();
        m.stack_gap = top - bottom;
    }
    m
}

fn check(t: Target) {
    let Some(bytes) = elf(t) else { return };
    let b = budgets();
    let n = t.name();
    let m = measure(t, &bytes);
    let (code_b, ram_b, stack_b, mem_b) = (
        budget(&b, n, "code"),
        budget(&b, n, "ram"),
        budget(&b, n, "stack"),
        budget(&b, n, "memory"),
    );
    let arena_plan = slcf_core::plan::arena_len(&t.config()) as u64;
    let (stack, ram) = match t {
        // A53: the linker script reserves exactly the stack budget.
        Target::A53 => (m.stack_section, m.ram_static + m.stack_section),
        // M7: cortex-m-rt's stack is the rest of SRAM; the budget is the part reserved for it.
        Target::M7 => (stack_b, m.ram_static + stack_b),
    };
    eprintln!("{n}: code {} B (budget {code_b}), ram {ram} B (budget {ram_b}, board {mem_b}), stack {stack} B (budget {stack_b}), arena {} B (plan {arena_plan})", m.code, m.arena);
    assert_eq!(
        m.arena, arena_plan,
        "{n}: SLCF_ARENA is not plan::arena_len"
    );
    assert!(
        m.code <= code_b,
        "{n}: .text+.rodata = {} B exceeds the code budget {code_b} B",
        m.code
    );
    assert!(
        ram <= ram_b,
        "{n}: .data+.bss+stack = {ram} B exceeds the RAM budget {ram_b} B"
    );
    assert!(
        ram_b <= mem_b,
        "{n}: RAM budget {ram_b} B is more than the board has ({mem_b} B)"
    );
    match t {
        Target::A53 => assert_eq!(
            stack, stack_b,
            "{n}: reserved stack differs from the budget"
        ),
        Target::M7 => {
            assert!(
                m.stack_gap >= stack_b,
                "{n}: only {} B left for the stack, budget {stack_b} B",
                m.stack_gap
            );
            let psram_b = budget(&b, n, "psram");
            eprintln!("{n}: psram {} B (budget {psram_b})", m.psram);
            assert!(
                m.psram <= psram_b,
                "{n}: .psram = {} B exceeds the PSRAM budget {psram_b} B",
                m.psram
            );
        }
    }
}

#[test]
fn a53_elf_fits_its_budgets() {
    check(Target::A53);
}

#[test]
fn m7_elf_fits_its_budgets() {
    check(Target::M7);
}

/// The README's "Memory budgets" table quotes budgets.toml exactly (the budgets a user reads are
/// the ones the test enforces).
#[test]
fn readme_quotes_the_budgets() {
    let readme =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../README.md"))
            .unwrap();
    let b = budgets();
    for (target, row_start, keys) in [
        ("a53", "| Cortex-A53", &["code", "ram", "stack"][..]),
        ("m7", "| Cortex-M7", &["code", "ram", "stack", "psram"][..]),
    ] {
        let row = readme
            .lines()
            .find(|l| l.starts_with(row_start))
            .unwrap_or_else(|| panic!("README has no budget row for {target}"));
        let numbers: Vec<u64> = row
            .split('|')
            .filter_map(|c| c.trim().parse().ok())
            .collect();
        let want: Vec<u64> = keys.iter().map(|k| budget(&b, target, k)).collect();
        assert_eq!(numbers, want, "README row for {target} vs budgets.toml");
    }
}
