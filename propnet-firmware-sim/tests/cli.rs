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

/// The settings `--mcu` stands for, spelt out (the path without `--mcu` with
/// `models/rope-mcu.pnb`), its plan's last step evaluated unless `--last-unevaluated`.
const MCU_SETTINGS: [&str; 10] = [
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
];

/// The JSON of one microcontroller-configuration rope episode without faults (fast: chain
/// graph, horizon 3, one Adam iteration per tick).
fn mcu_episode(extra: &[&str]) -> serde_json::Value {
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
    v["episodes"][0].clone()
}

/// The goal MSE of [`mcu_episode`] at a budget of 30 ms at 168 MHz: the rope-mcu tick's
/// estimated cycles fit with room, so every tick plans and the flags reach the metric.
fn mcu_metric(extra: &[&str]) -> f64 {
    let mut args = vec!["--budget-cycles", "5040000"];
    args.extend_from_slice(extra);
    mcu_episode(&args)["metric"].as_f64().expect("metric")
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
    // builds the chain graph (here with the microcontroller's settings, as --mcu has them);
    // --rope-graph full is refused.
    let chain = [
        MCU_SETTINGS.as_slice(),
        &[
            "--last-unevaluated",
            "--episodes",
            "1",
            "--faults",
            "none",
            "--budget-cycles",
            "5040000",
            "--json",
        ],
    ]
    .concat();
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

#[test]
fn the_m4_clock_judges_a_tick_by_its_work() {
    let json = mcu_episode;
    let counts = |e: &serde_json::Value| -> Vec<u64> {
        e["counts"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_u64().unwrap())
            .collect()
    };
    // The default clock: the rope-mcu tick's work fits 20 ms of the M4, every tick plans,
    // and the figures are the same on every run.
    let m4 = json(&[]);
    let cycles = m4["tick_cycles_max"].as_f64().unwrap();
    assert!(cycles <= 3_360_000.0, "{m4}");
    assert_eq!(counts(&m4)[0], 40, "{m4}");
    let again = json(&[]);
    for k in ["counts", "metric", "tick_cycles_mean", "tick_cycles_max"] {
        assert_eq!(again[k], m4[k], "{k}");
    }
    // A budget below the work: every tick overruns, at the same estimated cycles.
    let short = (cycles as u64 - 1).to_string();
    let over = json(&["--budget-cycles", &short]);
    assert_eq!(counts(&over)[0], 0, "{over}");
    assert_eq!(counts(&over)[5], 40, "every tick overruns: {over}");
    assert_eq!(over["tick_cycles_max"], m4["tick_cycles_max"]);
    // The same settings with the last step evaluated (the host MPC's default): a rollout
    // more, over 20 ms, so every tick overruns.
    let out = run(&[
        MCU_SETTINGS.as_slice(),
        &["--episodes", "1", "--faults", "none", "--json"],
    ]
    .concat());
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let checked = &v["episodes"][0];
    assert!(
        checked["tick_cycles_max"].as_f64().unwrap() > 3_360_000.0,
        "{checked}"
    );
    assert_eq!(counts(checked)[5], 40, "{checked}");
    // The host's time, as an option: on this rope-mcu model well within 5 s.
    let host = json(&["--clock", "host"]);
    assert_eq!(counts(&host)[0], 40, "{host}");
    // The firmware in the loop runs on its own clock.
    let out = run(&["--task", "rope", "--mcu", "--qemu", "--clock", "host"]);
    assert_eq!(out.status.code(), Some(2));
}
