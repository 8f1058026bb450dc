//! Puts memory.x on the linker path, refuses a bad build-time setting, and copies the blob to
//! embed to `$OUT_DIR/model.pnb`: `PROPNET_FW_BLOB` when set, else the task's shipped
//! microcontroller model (`models/{cradle,rope}-mcu.pnb`).
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap());
    fs::copy("memory.x", out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    for v in [
        "PROPNET_FW_BLOB",
        "PROPNET_FW_TASK",
        "PROPNET_FW_MODE",
        "PROPNET_FW_STEPS",
        "PROPNET_FW_ITERS",
    ] {
        println!("cargo:rerun-if-env-changed={v}");
    }
    let task = env::var("PROPNET_FW_TASK").unwrap_or_else(|_| "cradle".into());
    if !["cradle", "rope"].contains(&task.as_str()) {
        panic!("PROPNET_FW_TASK={task:?}: must be cradle or rope");
    }
    let mode = env::var("PROPNET_FW_MODE").unwrap_or_else(|_| "bench".into());
    match mode.as_str() {
        "bench" | "loop" => {}
        _ => panic!("PROPNET_FW_MODE={mode:?}: must be bench or loop"),
    }
    for v in ["PROPNET_FW_STEPS", "PROPNET_FW_ITERS"] {
        if let Ok(s) = env::var(v) {
            match s.parse::<usize>() {
                Ok(n) if n > 0 => {}
                _ => panic!("{v}={s:?}: must be a positive decimal integer"),
            }
        }
    }
    let blob = env::var_os("PROPNET_FW_BLOB")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(format!("../../models/{task}-mcu.pnb")));
    println!("cargo:rerun-if-changed={}", blob.display());
    if let Err(e) = fs::copy(&blob, out.join("model.pnb")) {
        panic!(
            "the blob to embed, {}: {e} (PROPNET_FW_BLOB names another blob file)",
            blob.display()
        );
    }
}
