//! Shared helpers of the cross-crate tests in `tests/`: locating the reference data and the
//! tools some tests need, and skipping with a banner (or failing, in CI) when they are absent.

use std::path::PathBuf;

#[path = "exercise.rs"]
mod exercise;
pub use exercise::exercise_blob;

/// Where the reference data is: `$PROPNET_REFERENCE`, else `../shared/reference` next to
/// the repository.
pub fn reference_root() -> PathBuf {
    match std::env::var_os("PROPNET_REFERENCE") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/reference"),
    }
}

/// The variable under which every test that needs an external input (the reference data,
/// `qemu-system-arm`, the `thumbv7em-none-eabihf` target) must run: with
/// `PROPNET_REQUIRE_ALL=1` (`.ci/run` sets it) a missing input fails the test; without it
/// the test prints a banner naming what it skipped and how to enable it, and passes.
pub const REQUIRE_ALL: &str = "PROPNET_REQUIRE_ALL";

/// Whether [`REQUIRE_ALL`] is set to `1`.
pub fn require_all() -> bool {
    std::env::var(REQUIRE_ALL).as_deref() == Ok("1")
}

/// The banner for `test`, skipped because `missing` is absent; `enable` says how to run it.
pub fn skip_banner(test: &str, missing: &str, enable: &str) -> String {
    format!(
        "\n!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!\n\
         !! SKIPPED {test}: {missing} not found.\n\
         !! To run it: {enable}.\n\
         !! ({REQUIRE_ALL}=1 makes this a failure; .ci/run sets it.)\n\
         !!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!\n"
    )
}

/// Skips `test` because `missing` is absent: prints [`skip_banner`] and returns; under
/// `PROPNET_REQUIRE_ALL=1` panics with the same banner instead.
pub fn skip(test: &str, missing: &str, enable: &str) {
    let msg = skip_banner(test, missing, enable);
    if require_all() {
        panic!("{msg}!! {REQUIRE_ALL}=1: a required input is missing.\n");
    }
    // Written to the process's stderr directly, not through `eprintln!`, which the test
    // harness captures (and hides for a passing test): a skip must be seen.
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr().lock(), "{msg}");
}

/// The reference directory for `test`, if present; when it is absent, [`skip`] (a banner
/// and `None`, or a failure under `PROPNET_REQUIRE_ALL=1`).
pub fn require_reference(test: &str) -> Option<PathBuf> {
    let root = reference_root();
    if root.join("authors").is_dir() {
        return Some(root);
    }
    skip(
        test,
        &format!("the reference data (`{}/authors`)", root.display()),
        "put the reference data at ../shared/reference next to the repository, or set \
         PROPNET_REFERENCE=<dir>",
    );
    None
}

/// Whether the Rust target `target` is installed (its standard library is in the sysroot).
pub fn rust_target_installed(target: &str) -> bool {
    std::process::Command::new("rustc")
        .args(["--print", "sysroot"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| {
            PathBuf::from(String::from_utf8_lossy(&o.stdout).trim())
                .join("lib/rustlib")
                .join(target)
                .is_dir()
        })
        .unwrap_or(false)
}

/// What `program --version` did, if it started.
fn version(program: &str) -> Option<std::process::Output> {
    std::process::Command::new(program)
        .arg("--version")
        .output()
        .ok()
}

/// Whether `program` runs (`program --version` starts; flip-link, a linker wrapper, exits
/// with an error there).
pub fn program_runs(program: &str) -> bool {
    version(program).is_some()
}

/// Whether `program --version` runs and succeeds (a program that is there but broken
/// does not).
pub fn program_answers(program: &str) -> bool {
    version(program).is_some_and(|o| o.status.success())
}
