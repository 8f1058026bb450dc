//! The `propnet-firmware-sim` command line: `--seed` and `--lr` reach the loop, and a bad
//! learning rate is refused before boot; a closed stdout ends the run quietly.

use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_propnet-firmware-sim"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args(args)
        .output()
        .expect("run propnet-firmware-sim")
}

/// The goal MSE of one microcontroller-configuration rope episode (fast: chain graph,
/// horizon 3, one Adam iteration per tick).
fn mcu_metric(extra: &[&str]) -> f64 {
    let mut args = vec![
        "--task",
        "rope",
        "--mcu",
        "--episodes",
        "1",
        "--faults",
        "none",
        "--json",
    ];
    args.extend_from_slice(extra);
    let out = run(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("a JSON line");
    let v: serde_json::Value = serde_json::from_str(last).expect("JSON");
    v["episodes"][0]["metric"].as_f64().expect("metric")
}

#[test]
fn a_bad_learning_rate_is_refused() {
    for lr in ["0", "-1", "NaN", "inf"] {
        let flag = format!("--lr={lr}");
        let out = run(&["--task", "rope", "--mcu", "--episodes", "1", &flag]);
        assert_eq!(out.status.code(), Some(2), "--lr {lr}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--lr"), "--lr {lr}: {err}");
    }
}

#[test]
fn seed_and_learning_rate_reach_the_rope_loop() {
    let default = mcu_metric(&[]);
    // The defaults are the ones the flags name.
    assert_eq!(default, mcu_metric(&["--seed", "2019", "--lr", "40"]));
    assert_ne!(default, mcu_metric(&["--seed", "2020"]));
    assert_ne!(default, mcu_metric(&["--lr", "10"]));
}

#[test]
fn the_rope_graph_is_the_one_the_blob_records() {
    // models/rope-mcu.pnb records the chain layout: without --rope-graph or --mcu the loop
    // builds the chain graph (at the microcontroller horizon); --rope-graph full is refused.
    let chain = [
        "--task",
        "rope",
        "--model",
        "models/rope-mcu.pnb",
        "--horizon",
        "3",
        "--iters",
        "1",
        "--lr",
        "40",
        "--episodes",
        "1",
        "--faults",
        "none",
        "--json",
    ];
    let out = run(&chain);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("chain graph"), "{stdout}");
    let v: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(
        v["episodes"][0]["metric"].as_f64().unwrap(),
        mcu_metric(&[])
    );
    let mut full = chain.to_vec();
    full.extend_from_slice(&["--rope-graph", "full"]);
    let out = run(&full);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("trained on the chain graph"), "{err}");
    // The microcontroller configuration (chain) with a full-graph model: refused at boot.
    let out = run(&[
        "--task",
        "rope",
        "--mcu",
        "--model",
        "models/rope-propnet.pnb",
        "--episodes",
        "1",
    ]);
    assert_eq!(out.status.code(), Some(3));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("boot refused") && stdout.contains("full graph"),
        "{stdout}"
    );
}

#[test]
fn a_closed_stdout_ends_the_run_quietly() {
    // The reader goes away at once (as `| head -1` does after one line); twenty episodes
    // print long after that, so their writes meet a closed pipe.
    let mut child = Command::new(env!("CARGO_BIN_EXE_propnet-firmware-sim"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args([
            "--task",
            "rope",
            "--mcu",
            "--episodes",
            "20",
            "--faults",
            "none",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn propnet-firmware-sim");
    drop(child.stdout.take());
    let out = child
        .wait_with_output()
        .expect("wait for propnet-firmware-sim");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(0), "{err}");
}
