//! Shared helpers of the cross-crate tests in `tests/`: locating the reference data and the
//! tools some tests need, and skipping with a banner (or failing, in CI) when they are absent.

use std::path::PathBuf;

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

/// Whether `program` runs (`program --version` starts).
pub fn program_runs(program: &str) -> bool {
    std::process::Command::new(program)
        .arg("--version")
        .output()
        .is_ok()
}

/// Loads `bytes` as a blob (after recomputing the header CRC if `reseal`), binds it to a
/// small workspace and runs every call on a small graph; returns what happened at each
/// stage. Must never panic, whatever the bytes: the fuzz targets and the regression test
/// run the same sequence.
pub fn exercise_blob(bytes: &[u8], reseal: bool) -> String {
    use propnet_core::blob::{CRC, PREFIX_LEN};
    use propnet_core::{Engine, Graph, Model, Workspace};
    let mut bytes = bytes.to_vec();
    if reseal && bytes.len() >= PREFIX_LEN {
        let hl = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
        if hl >= 4 && PREFIX_LEN + hl <= bytes.len() {
            let crc = CRC.checksum(&bytes[PREFIX_LEN..PREFIX_LEN + hl - 4]);
            bytes[PREFIX_LEN + hl - 4..PREFIX_LEN + hl].copy_from_slice(&crc.to_le_bytes());
        }
    }
    let blob = propnet_train::blobio::AlignedBlob::from_bytes(&bytes);
    let model = match Model::from_blob(blob.bytes()) {
        Ok(m) => m,
        Err(e) => return format!("refused: {e}"),
    };
    let mut ws = Box::new(Workspace::<4, 8, 8192>::new());
    let mut engine = match Engine::new(model.clone(), &mut ws) {
        Ok(e) => e,
        Err(e) => return format!("bind refused: {e}"),
    };
    let dims = model.spec().graph_dims();
    let Ok(mut g) = Graph::<4, 8>::new(dims) else {
        return "graph dims refused".into();
    };
    let z = [0.5f32; 8];
    for _ in 0..3 {
        let _ = g.add_object(&z[..dims.state], &z[..dims.attr], &z[..dims.action]);
    }
    let _ = g.add_relation(0, 1, &z[..dims.rel_attr]);
    let _ = g.add_relation(2, 2, &z[..dims.rel_attr]);
    let mut out = String::new();
    out += &format!("predict: {:?}\n", engine.predict(&g).map(|o| o.len()));
    out += &format!("step: {:?}\n", engine.step(&mut g));
    out += &format!("decode: {:?}\n", engine.decode(&g).map(|d| d.decoded.len()));
    let h = model.spec().history as usize;
    let zl = model.spec().latent_width();
    let a = model.spec().dims.action as usize;
    out += &format!(
        "roll: {:?}\n",
        engine
            .roll(&vec![0.1; h * zl], &vec![0.2; h * a])
            .map(|o| o.len())
    );
    out
}
