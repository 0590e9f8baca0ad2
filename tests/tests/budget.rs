//! Memory budgets: the arena of SLCF-S (int8) is at most 12 MiB and of SLCF-T (int8) at most
//! 1.5 MiB; `slcf budget` prints the plan and ends with `arena_bytes: N`; the plan never
//! places two simultaneously live buffers on the same bytes; sizes follow docs/contracts.md.
use std::path::PathBuf;
use std::process::Command as Process;

use slcf_core::config::{Config, LayerId, Precision, LAYERS, SLCF_S, SLCF_T};
use slcf_core::plan::{arena_len, elem_size, BufId, Plan, Step, ARENA_ALIGN, BUFS, NUM_BUFS};
use slcf_host::cli::budget;

const MIB: usize = 1 << 20;

/// Compile-time use, as a firmware sizing a static arena does.
const S_ARENA: usize = arena_len(&SLCF_S);
const T_ARENA: usize = arena_len(&SLCF_T);
static _T_STATIC_ARENA: [u8; T_ARENA] = [0; T_ARENA];

fn all_configs() -> Vec<Config> {
    let mut v = Vec::new();
    for base in [SLCF_S, SLCF_T] {
        for p in [Precision::Int8, Precision::F32, Precision::F16] {
            v.push(Config {
                precision: p,
                ..base
            });
        }
    }
    v
}

// The budgets at compile time (a firmware's static arena is sized the same way).
const _: () = assert!(S_ARENA <= 12 * MIB, "SLCF-S int8 arena above 12 MiB");
const _: () = assert!(T_ARENA * 2 <= 3 * MIB, "SLCF-T int8 arena above 1.5 MiB");

#[test]
fn arenas_fit_the_targets() {
    let s = Plan::new(&SLCF_S).arena_len();
    let t = Plan::new(&SLCF_T).arena_len();
    assert_eq!((s, t), (S_ARENA, T_ARENA));
    assert!(s <= 12 * MIB, "SLCF-S int8 arena {s} > 12 MiB");
    assert!(t * 2 <= 3 * MIB, "SLCF-T int8 arena {t} > 1.5 MiB");
    eprintln!("arena_bytes: SLCF-S int8 {s}, SLCF-T int8 {t}");
}

#[test]
fn no_two_live_buffers_share_bytes() {
    for cfg in all_configs() {
        let p = Plan::new(&cfg);
        assert_eq!(p.error(), None);
        let b = p.buffers();
        let mut checked = 0;
        for i in 0..NUM_BUFS {
            assert_eq!(b[i].id, BUFS[i]);
            assert_eq!(b[i].offset % ARENA_ALIGN, 0, "{:?}", b[i].id);
            assert!(b[i].offset + b[i].size <= p.used_len());
            assert_eq!(p.arena_len(), p.used_len() + ARENA_ALIGN);
            for j in i + 1..NUM_BUFS {
                let (x, y) = (&b[i], &b[j]);
                let live = x.first <= y.last && y.first <= x.last;
                let mem = x.size > 0
                    && y.size > 0
                    && x.offset < y.offset + y.size
                    && y.offset < x.offset + x.size;
                assert!(
                    !(live && mem),
                    "{:?} and {:?} overlap while both live",
                    x.id,
                    y.id
                );
                checked += 1;
            }
        }
        assert_eq!(checked, NUM_BUFS * (NUM_BUFS - 1) / 2);
        // Reuse happens: the arena is well below the sum of all buffers.
        let sum: usize = b.iter().map(|x| x.size).sum();
        assert!(p.used_len() < sum);
        assert!(p.used_len() >= p.peak_live());
    }
}

#[test]
fn buffer_sizes_follow_the_contract() {
    for cfg in all_configs() {
        let p = Plan::new(&cfg);
        let e = elem_size(cfg.precision);
        let img = cfg.image().len();
        let l = [cfg.grid(0).len(), cfg.grid(1).len(), cfg.grid(2).len()];
        let ch = cfg.ch.map(|c| c as usize);
        let lat = cfg.lat as usize;
        let max_w = LAYERS
            .iter()
            .map(|&id| cfg.conv(id).weight_len())
            .max()
            .unwrap();
        let expect = |id: BufId| -> usize {
            match id {
                BufId::H1a | BufId::H1b => ch[0] * l[0] * e,
                BufId::H2a | BufId::H2b => ch[1] * l[1] * e,
                BufId::VoxPix => 4 * l[0],
                BufId::VoxDepth => 2 * l[0],
                BufId::Labels => l[0],
                BufId::WScratch => {
                    if cfg.precision == Precision::F16 {
                        4 * max_w
                    } else {
                        0
                    }
                }
                BufId::Img => 3 * img * e,
                BufId::Depth | BufId::DepthTmp => 2 * img,
                BufId::C0 => cfg.enc[0] as usize * cfg.enc_dims(0).len() * e,
                BufId::C1 => cfg.enc[1] as usize * cfg.enc_dims(1).len() * e,
                BufId::C2 => cfg.enc[2] as usize * cfg.enc_dims(2).len() * e,
                BufId::C3 => cfg.enc[3] as usize * cfg.enc_dims(3).len() * e,
                BufId::Lat1 => lat * cfg.lateral_dims(0).len() * e,
                BufId::Lat2 => lat * cfg.lateral_dims(1).len() * e,
                BufId::Lat3 => lat * cfg.lateral_dims(2).len() * e,
                BufId::G | BufId::E1 | BufId::Hd => ch[0] * l[0] * e,
                BufId::D1 | BufId::E2 => ch[1] * l[1] * e,
                BufId::D2 | BufId::E3 => ch[2] * l[2] * e,
                BufId::U3 => ch[1] * l[2] * e,
                BufId::W2 => 4 * l[1],
                BufId::U2 => ch[0] * l[1] * e,
                BufId::W1 => 4 * l[0],
            }
        };
        for b in p.buffers() {
            assert_eq!(b.size, expect(b.id), "{:?} {:?}", b.id, cfg.precision);
            assert_eq!(p.range(b.id), b.offset..b.offset + b.size);
        }
    }
    // Spot checks against hand-computed SLCF-S int8 figures.
    let p = Plan::new(&SLCF_S);
    assert_eq!(p.get(BufId::H1a).size, 8 * 128 * 128 * 16);
    assert_eq!(p.get(BufId::C0).size, 16 * 185 * 610);
    assert_eq!(SLCF_S.conv(LayerId::E3).weight_len(), 32 * 32 * 27);
}

#[test]
fn lifetimes_follow_the_schedule() {
    let p = Plan::new(&SLCF_S);
    let life = |id| {
        let b = p.get(id);
        (b.first, b.last)
    };
    assert_eq!(life(BufId::DepthTmp), (Step::Depth, Step::Depth));
    assert_eq!(life(BufId::E1), (Step::E1, Step::F1));
    assert_eq!(life(BufId::E2), (Step::E2, Step::F2));
    assert_eq!(life(BufId::C1), (Step::C1, Step::Lat1));
    assert_eq!(life(BufId::Lat1), (Step::Lat1, Step::Gdp));
    assert_eq!(life(BufId::W1), (Step::Warp1, Step::F1));
    for id in [
        BufId::H1a,
        BufId::H2b,
        BufId::VoxPix,
        BufId::Labels,
        BufId::WScratch,
    ] {
        assert!(id.is_persistent());
        assert_eq!(life(id), (Step::Prep, Step::Cls));
    }
}

/// What `slcf budget ARGS...` prints, through the real command-line parser.
fn budget_text(args: &[&str]) -> String {
    let mut argv = vec!["slcf", "budget"];
    argv.extend_from_slice(args);
    budget::render_argv(argv).unwrap()
}

fn last_line_value(text: &str) -> usize {
    let last = text.lines().last().unwrap();
    let n = last
        .strip_prefix("arena_bytes: ")
        .unwrap_or_else(|| panic!("last line {last:?}"));
    assert_eq!(
        text.lines()
            .filter(|l| l.starts_with("arena_bytes"))
            .count(),
        1
    );
    n.parse().unwrap()
}

#[test]
fn budget_command_prints_the_plan() {
    for (name, cfg, bound) in [
        ("slcf-s", SLCF_S, 12 * MIB),
        ("slcf-t", SLCF_T, 3 * MIB / 2),
    ] {
        let text = budget_text(&["--config", name]);
        let n = last_line_value(&text);
        assert_eq!(n, arena_len(&cfg));
        assert!(n <= bound, "{name}: {n}");
        for id in BUFS {
            assert!(
                text.lines().any(|l| l.starts_with(id.name())),
                "{name}: no row {}",
                id.name()
            );
        }
        assert!(text.contains("e1..f1"), "{text}");
        for p in ["int8", "f32", "f16"] {
            let t = budget_text(&["--config", name, "--precision", p]);
            let want = Config {
                precision: precision_of(p),
                ..cfg
            };
            assert_eq!(last_line_value(&t), arena_len(&want));
        }
    }
    assert!(budget::render_argv(["slcf", "budget", "--config", "slcf-x"]).is_err());
    assert!(budget::render_argv(["slcf", "budget"]).is_err());
}

fn precision_of(p: &str) -> Precision {
    match p {
        "int8" => Precision::Int8,
        "f32" => Precision::F32,
        _ => Precision::F16,
    }
}

/// The `slcf` binary next to this test's executable (`target/<profile>/slcf`), if built.
fn slcf_binary() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("CARGO_BIN_EXE_slcf") {
        return Some(PathBuf::from(p));
    }
    let exe = std::env::current_exe().ok()?;
    let profile_dir = exe.parent()?.parent()?;
    let bin = profile_dir.join(format!("slcf{}", std::env::consts::EXE_SUFFIX));
    bin.is_file().then_some(bin)
}

/// Runs the real binary when it has been built (`cargo build -p slcf-host`): it must exit 0, print
/// every buffer row and end with one `arena_bytes: N` line within the budget. (The exact text is
/// checked against the library above; a stale binary may differ in cosmetics, not in contract.)
#[test]
fn budget_binary_prints_the_plan() {
    let Some(bin) = slcf_binary() else {
        slcf_tests::skip("slcf binary not built next to the tests (cargo build -p slcf-host)");
        return;
    };
    for (name, bound) in [("slcf-s", 12 * MIB), ("slcf-t", 3 * MIB / 2)] {
        let out = Process::new(&bin)
            .args(["budget", "--config", name])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let stdout = String::from_utf8(out.stdout).unwrap();
        let n = last_line_value(stdout.trim_end());
        assert!(n <= bound, "{name}: {n}");
        for id in BUFS {
            assert!(
                stdout.lines().any(|l| l.starts_with(id.name())),
                "{name}: {}",
                id.name()
            );
        }
    }
    let bad = Process::new(&bin)
        .args(["budget", "--config", "nope"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
}
