//! The workspace's task runner (`cargo xtask`, an alias in `.cargo/config.toml`).
//!
//! `cargo xtask test [ARGS]`, the README's test command and the one `.ci/run` runs:
//!
//! 1. installs what the firmware tests need, each only when missing, saying what it installs:
//!    the rustup targets and components of `rust-toolchain.toml` (`rustup target add`), Debian's
//!    `qemu-system-arm` package (`qemu-system-arm` and `qemu-system-aarch64`; `apt-get`, as
//!    root or through passwordless `sudo`) and `defmt-print` [`DEFMT_PRINT_VERSION`]
//!    (`cargo install --locked`; decodes the firmware's log). What it cannot install it says,
//!    and goes on: the tests that need it skip with a reason;
//! 2. runs [`TEST_COMMAND`] with `ARGS` appended, with `$SLCF_SKIP_LOG` naming a fresh file
//!    under `target/xtask/` where every skipping test appends `GROUP<TAB>REASON`
//!    (`slcf_tests::skip`);
//! 3. ends with one line naming every skipped group, `skipped: firmware_qemu
//!    (qemu-system-aarch64 not installed), ...`, or `skipped: none`.
//!
//! Exits with the test command's status; under `CI=true` also non-zero when anything skipped
//! (the tests themselves already fail there instead of skipping).

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Instant;

/// The workspace test command (after `cargo`); `cargo xtask test ARGS` appends `ARGS`.
pub const TEST_COMMAND: &[&str] = &[
    "test",
    "--release",
    "--workspace",
    "--features",
    "slcf-tests/train",
];

/// The `defmt-print` release the firmware's defmt version decodes with.
pub const DEFMT_PRINT_VERSION: &str = "1.2.0";

/// The emulators of the firmware tests; Debian's package [`QEMU_PACKAGE`] has both.
const QEMUS: &[&str] = &["qemu-system-aarch64", "qemu-system-arm"];
const QEMU_PACKAGE: &str = "qemu-system-arm";

/// The embedded targets of `rust-toolchain.toml` (the firmware builds and their tests).
const TARGETS: &[&str] = &["aarch64-unknown-none", "thumbv7em-none-eabihf"];
/// Its components (`.ci/run`'s lints).
const COMPONENTS: &[&str] = &["rustfmt", "clippy"];

/// The environment variable of the skip log (the same as `slcf_tests::SKIP_LOG_ENV`).
const SKIP_LOG_ENV: &str = "SLCF_SKIP_LOG";

fn main() -> ExitCode {
    let mut args = std::env::args_os().skip(1);
    match args.next().and_then(|a| a.into_string().ok()).as_deref() {
        Some("test") => test(args.collect()),
        Some("-h" | "--help" | "help") => {
            println!("{}", usage());
            ExitCode::SUCCESS
        }
        _ => {
            eprintln!("{}", usage());
            ExitCode::from(2)
        }
    }
}

fn usage() -> String {
    format!(
        "usage: cargo xtask test [ARGS]\n\n  installs what the tests need when missing (rustup targets {}, \
         {QEMU_PACKAGE} via apt-get, defmt-print {DEFMT_PRINT_VERSION}),\n  runs `cargo {} [ARGS]` \
         and ends with one line naming the skipped test groups",
        TARGETS.join(", "),
        TEST_COMMAND.join(" ")
    )
}

/// The workspace root (this crate's parent folder).
fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

fn note(msg: &str) {
    eprintln!("xtask: {msg}");
}

fn cargo() -> OsString {
    std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into())
}

fn test(extra: Vec<OsString>) -> ExitCode {
    let t0 = Instant::now();
    let root = workspace_root();
    // rustc, rustup and cargo then see the workspace's rust-toolchain.toml.
    if let Err(e) = std::env::set_current_dir(&root) {
        note(&format!("cannot enter {}: {e}", root.display()));
    }
    install_rust_parts();
    install_qemu();
    install_defmt_print();

    let log_dir = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target"))
        .join("xtask");
    let log = log_dir.join(format!("skipped-{}.tsv", std::process::id()));
    if let Err(e) = std::fs::create_dir_all(&log_dir) {
        note(&format!("cannot create {}: {e}", log_dir.display()));
    }
    // A fresh file: the tests only append.
    let _ = std::fs::remove_file(&log);

    let shown: Vec<String> = extra
        .iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    note(&format!(
        "running: cargo {}{}{}",
        TEST_COMMAND.join(" "),
        if shown.is_empty() { "" } else { " " },
        shown.join(" ")
    ));
    let status = Command::new(cargo())
        .args(TEST_COMMAND)
        .args(&extra)
        .env(SKIP_LOG_ENV, &log)
        .current_dir(&root)
        .status();
    let ok = match &status {
        Ok(s) => s.success(),
        Err(e) => {
            note(&format!("cannot run cargo: {e}"));
            false
        }
    };
    let skipped = std::fs::read_to_string(&log)
        .map(|text| skip_groups(&text))
        .unwrap_or_default();
    let _ = std::fs::remove_file(&log);

    let ci = std::env::var("CI").as_deref() == Ok("true");
    note(&format!(
        "tests {} after {:.0} s",
        if ok { "passed" } else { "FAILED" },
        t0.elapsed().as_secs_f64()
    ));
    if ci && !skipped.is_empty() {
        note("CI=true: a skipped test is a failure");
    }
    println!("{}", summary(&skipped));
    match status {
        Ok(s) if !s.success() => {
            ExitCode::from(s.code().and_then(|c| u8::try_from(c).ok()).unwrap_or(1))
        }
        Ok(_) if ci && !skipped.is_empty() => ExitCode::from(1),
        Ok(_) => ExitCode::SUCCESS,
        Err(_) => ExitCode::from(1),
    }
}

/// The skip log's `GROUP<TAB>REASON` lines as group -> distinct reasons (in first-seen order),
/// groups sorted by name.
fn skip_groups(text: &str) -> BTreeMap<String, Vec<String>> {
    let mut groups: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for line in text.lines() {
        let (group, why) = line.split_once('\t').unwrap_or((line, ""));
        let (group, why) = (group.trim(), why.trim());
        if group.is_empty() {
            continue;
        }
        let reasons = groups.entry(group.to_string()).or_default();
        if !why.is_empty() && !reasons.iter().any(|r| r == why) {
            reasons.push(why.to_string());
        }
    }
    groups
}

/// The one summary line: `skipped: none` or `skipped: G1 (R1; R2), G2 (R3)`.
fn summary(groups: &BTreeMap<String, Vec<String>>) -> String {
    if groups.is_empty() {
        return "skipped: none".to_string();
    }
    let parts: Vec<String> = groups
        .iter()
        .map(|(g, reasons)| {
            if reasons.is_empty() {
                g.clone()
            } else {
                format!("{g} ({})", reasons.join("; "))
            }
        })
        .collect();
    format!("skipped: {}", parts.join(", "))
}

/// The first executable file `name` on `$PATH`.
fn find_in_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(name))
        .find(|p| is_executable(p))
}

fn is_executable(p: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(p)
            .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
            .unwrap_or(false)
    }
    #[cfg(not(unix))]
    {
        p.is_file()
    }
}

/// Runs `cmd`, printing it first; true when it exits 0.
fn run(cmd: &mut Command) -> bool {
    let shown = std::iter::once(cmd.get_program())
        .chain(cmd.get_args())
        .map(|a| a.to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join(" ");
    note(&format!("$ {shown}"));
    match cmd.status() {
        Ok(s) if s.success() => true,
        Ok(s) => {
            note(&format!("`{shown}` failed: {s}"));
            false
        }
        Err(e) => {
            note(&format!("cannot run `{shown}`: {e}"));
            false
        }
    }
}

/// Quiet probe: true when `prog args` runs and exits 0.
fn succeeds(prog: &str, args: &[&str]) -> bool {
    Command::new(prog)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// What `rust-toolchain.toml` lists: rustup installs it on first use unless told not to
/// (`RUSTUP_AUTO_INSTALL=0`) or too old; added here when still missing. The targets are looked
/// up in rustc's sysroot (also without rustup), the components in `rustup component list`.
fn install_rust_parts() {
    let Ok(out) = Command::new("rustc").args(["--print", "sysroot"]).output() else {
        note("cannot run rustc: the firmware tests will skip");
        return;
    };
    let sysroot = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    let targets: Vec<&str> = TARGETS
        .iter()
        .copied()
        .filter(|t| !sysroot.join("lib/rustlib").join(t).join("lib").is_dir())
        .collect();
    let rustup = find_in_path("rustup").is_some();
    let components: Vec<&str> = match Command::new("rustup")
        .args(["component", "list", "--installed"])
        .output()
    {
        Ok(o) if rustup && o.status.success() => {
            let have = String::from_utf8_lossy(&o.stdout).into_owned();
            COMPONENTS
                .iter()
                .copied()
                .filter(|c| !have.lines().any(|l| l.starts_with(&format!("{c}-"))))
                .collect()
        }
        _ => vec![],
    };
    if !targets.is_empty() && !rustup {
        note(&format!(
            "the Rust targets {} are missing and there is no rustup to add them: the firmware \
             tests will skip",
            targets.join(", ")
        ));
        return;
    }
    if !components.is_empty() {
        note(&format!(
            "installing the Rust components {}",
            components.join(", ")
        ));
        run(Command::new("rustup")
            .args(["component", "add"])
            .args(&components));
    }
    if !targets.is_empty() {
        note(&format!(
            "installing the Rust targets {}",
            targets.join(", ")
        ));
        if !run(Command::new("rustup")
            .args(["target", "add"])
            .args(&targets))
        {
            note("the firmware tests that need them will skip");
        }
    }
}

/// How to run a command as root: `Some([])` when root already, `Some(["sudo", "-n"])` with
/// passwordless sudo, `None` otherwise.
fn root_prefix() -> Option<Vec<&'static str>> {
    let uid = Command::new("id")
        .arg("-u")
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if uid.as_deref() == Some("0") {
        return Some(vec![]);
    }
    if find_in_path("sudo").is_some() && succeeds("sudo", &["-n", "true"]) {
        return Some(vec!["sudo", "-n"]);
    }
    None
}

/// QEMU from the distribution's packages (Debian/Ubuntu `apt-get`), when root or sudo allows.
fn install_qemu() {
    let missing: Vec<&str> = QEMUS
        .iter()
        .copied()
        .filter(|q| find_in_path(q).is_none())
        .collect();
    if missing.is_empty() {
        return;
    }
    let why = format!("{} not found on PATH", missing.join(" and "));
    if find_in_path("apt-get").is_none() {
        note(&format!(
            "{why} and no apt-get to install {QEMU_PACKAGE}: install QEMU yourself, or the \
             QEMU tests will skip"
        ));
        return;
    }
    let Some(prefix) = root_prefix() else {
        note(&format!(
            "{why}; installing {QEMU_PACKAGE} needs root or passwordless sudo: run `sudo apt-get \
             install {QEMU_PACKAGE}` yourself, or the QEMU tests will skip"
        ));
        return;
    };
    note(&format!(
        "{why}: installing Debian's {QEMU_PACKAGE} (apt-get update, apt-get install)"
    ));
    let apt = |args: &[&str]| {
        let mut cmd = Command::new(prefix.first().copied().unwrap_or("apt-get"));
        if !prefix.is_empty() {
            cmd.args(&prefix[1..])
                .args(["env", "DEBIAN_FRONTEND=noninteractive", "apt-get"]);
        }
        cmd.args(args).env("DEBIAN_FRONTEND", "noninteractive");
        run(&mut cmd)
    };
    let installed = apt(&["-q", "update"])
        && apt(&[
            "-q",
            "install",
            "-y",
            "--no-install-recommends",
            QEMU_PACKAGE,
        ]);
    let still: Vec<&str> = QEMUS
        .iter()
        .copied()
        .filter(|q| find_in_path(q).is_none())
        .collect();
    if !installed || !still.is_empty() {
        note(&format!(
            "could not install {}: the QEMU tests will skip",
            if still.is_empty() { &missing } else { &still }.join(" and ")
        ));
    }
}

/// `defmt-print` on `$PATH` or in cargo's bin folder.
fn defmt_print_candidates() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = find_in_path("defmt-print").into_iter().collect();
    if let Some(h) = std::env::var_os("CARGO_HOME") {
        v.push(PathBuf::from(h).join("bin/defmt-print"));
    }
    if let Some(h) = std::env::var_os("HOME") {
        v.push(PathBuf::from(h).join(".cargo/bin/defmt-print"));
    }
    v
}

/// `defmt-print` [`DEFMT_PRINT_VERSION`] (`cargo install --locked`), when it is not there.
fn install_defmt_print() {
    let has = defmt_print_candidates().iter().any(|p| {
        Command::new(p)
            .arg("--version")
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).contains(DEFMT_PRINT_VERSION))
            .unwrap_or(false)
    });
    if has {
        return;
    }
    note(&format!(
        "installing defmt-print {DEFMT_PRINT_VERSION} (decodes the firmware's log; cargo install)"
    ));
    let ok = run(Command::new(cargo()).args([
        "install",
        "defmt-print",
        "--locked",
        "--version",
        DEFMT_PRINT_VERSION,
    ]));
    if !ok {
        note("without defmt-print the firmware logs are not decoded (the tests still run)");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_names_every_skipped_group_once() {
        let log = "firmware_qemu\tqemu-system-aarch64 not installed\n\
                   kernels_a53\tqemu-system-aarch64 not installed\n\
                   firmware_qemu\tqemu-system-arm not installed\n\
                   firmware_qemu\tqemu-system-aarch64 not installed\n";
        assert_eq!(
            summary(&skip_groups(log)),
            "skipped: firmware_qemu (qemu-system-aarch64 not installed; qemu-system-arm not \
             installed), kernels_a53 (qemu-system-aarch64 not installed)"
        );
        assert_eq!(summary(&skip_groups("")), "skipped: none");
    }

    fn read(rel: &str) -> String {
        let p = workspace_root().join(rel);
        std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    }

    /// The README's set-up section: two paragraphs, "Run the main job" and "Run the tests",
    /// each followed by its one command on an indented line; the test command is this crate's,
    /// and the section names the command it runs.
    #[test]
    fn readme_setup_names_the_two_commands() {
        let readme = read("README.md");
        let section = readme
            .split("\n## Set up on a fresh machine\n")
            .nth(1)
            .and_then(|s| s.split("\n## ").next())
            .expect("README has a \"Set up on a fresh machine\" section");
        let commands: Vec<&str> = section
            .lines()
            .filter_map(|l| l.strip_prefix("    "))
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect();
        assert_eq!(
            commands,
            [
                "cargo run --release -p slcf-host --bin slcf -- demo",
                "cargo xtask test"
            ],
            "the set-up section's commands"
        );
        let paragraphs: Vec<&str> = section
            .split("\n\n")
            .map(str::trim)
            .filter(|p| !p.is_empty() && !p.starts_with("cargo "))
            .collect();
        assert_eq!(paragraphs.len(), 2, "{paragraphs:?}");
        assert!(
            paragraphs[0].starts_with("Run the main job"),
            "{}",
            paragraphs[0]
        );
        assert!(
            paragraphs[1].starts_with("Run the tests"),
            "{}",
            paragraphs[1]
        );
        let flat = section.split_whitespace().collect::<Vec<_>>().join(" ");
        let test_command = format!("cargo {}", TEST_COMMAND.join(" "));
        assert!(
            flat.contains(&test_command),
            "README names `{test_command}`"
        );
        assert!(flat.contains("defmt-print") && flat.contains(DEFMT_PRINT_VERSION));
        assert!(flat.contains(QEMU_PACKAGE));
    }

    /// `.ci/run` runs the README's test command, and the alias and toolchain file it relies on
    /// are there.
    #[test]
    fn ci_runs_the_readme_test_command() {
        let ci = read(".ci/run");
        assert!(
            ci.lines().any(|l| l.trim() == "cargo xtask test"),
            ".ci/run runs `cargo xtask test`"
        );
        let config = read(".cargo/config.toml");
        assert!(
            config.contains(r#"xtask = "run --release -q -p xtask --""#),
            "{config}"
        );
        let toolchain = read("rust-toolchain.toml");
        for t in TARGETS.iter().chain(COMPONENTS) {
            assert!(
                toolchain.contains(&format!("\"{t}\"")),
                "rust-toolchain.toml lists {t}"
            );
        }
    }
}
