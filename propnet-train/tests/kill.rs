//! Nothing is lost on a kill: `propnet train` killed with SIGKILL at random points (also in
//! the middle of a checkpoint write) and restarted with `--resume` each time ends with the
//! weights, Adam's state, the weight average and the progress of the same run done without
//! interruption.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const EPOCHS: usize = 8;

fn train_cmd(data: &Path, out: &Path, resume: bool) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_propnet"));
    c.args([
        "train", "--scene", "cradle", "--model", "propnet", "--size", "tiny",
    ])
    .args(["--steps", "2", "--epochs", &EPOCHS.to_string()])
    .args([
        "--iters",
        "40",
        "--batch",
        "4",
        "--lr",
        "3e-3",
        "--patience",
        "1",
    ])
    .args([
        "--valid-frac",
        "0.25",
        "--valid-rollouts",
        "1",
        "--noise",
        "0.01",
    ])
    .args(["--seed", "9", "--stop-patience", "100", "--average", "0.5"])
    .arg("--data")
    .arg(data)
    .arg("--out")
    .arg(out)
    .env("RAYON_NUM_THREADS", "1")
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::null());
    if resume {
        c.arg("--resume");
    }
    c
}

fn ckpt(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".ckpt");
    PathBuf::from(s)
}

/// The checkpoint's weights and weight average (the files its state.json names), its Adam
/// state's bytes and its progress without the timings.
fn snapshot(out: &Path) -> (Vec<f32>, Vec<u8>, serde_json::Value) {
    let dir = ckpt(out);
    let mut st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("state.json")).unwrap()).unwrap();
    let w = st["weights_file"].as_str().unwrap().to_string();
    let o = st["optim_file"].as_str().unwrap().to_string();
    let blob = propnet_train::blobio::AlignedBlob::read(&dir.join(w)).unwrap();
    let mut weights = propnet_core::blob::parse(blob.bytes())
        .unwrap()
        .weights
        .to_vec();
    // The weight average's, after the weights.
    let a = st["average_file"]
        .as_str()
        .expect("the runs average")
        .to_string();
    let avg = propnet_train::blobio::AlignedBlob::read(&dir.join(a)).unwrap();
    weights.extend_from_slice(propnet_core::blob::parse(avg.bytes()).unwrap().weights);
    let optim = std::fs::read(dir.join(o)).unwrap();
    // Column 4 of each epoch is graphs/s, a timing.
    for h in st["history"].as_array_mut().unwrap() {
        h[4] = serde_json::Value::Null;
    }
    (weights, optim, st)
}

/// A scratch directory `<tmp>/<name>-<pid>` with a small cradle dataset and the
/// uninterrupted run (`straight.pnb`) done in it; returns the directory, the dataset and
/// how long that run took.
fn setup(name: &str) -> (PathBuf, PathBuf, Duration) {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join("cradle.safetensors");
    propnet_train::dataset::write_safetensors(
        &data,
        &propnet_train::dataset::generate_cradle(8, 7, false).unwrap(),
    )
    .unwrap();
    let t0 = Instant::now();
    let ok = train_cmd(&data, &dir.join("straight.pnb"), false)
        .status()
        .unwrap()
        .success();
    assert!(ok, "the uninterrupted run failed");
    (dir, data, t0.elapsed())
}

/// A run that dies at each step of a checkpoint write (`PROPNET_FAULT_CHECKPOINT`) resumes
/// from the last complete checkpoint and ends where an uninterrupted run does.
#[test]
fn a_run_killed_inside_a_checkpoint_write_resumes_to_the_same_state() {
    let (dir, data, _) = setup("propnet-ckfault");
    let (wa, _, sa) = snapshot(&dir.join("straight.pnb"));
    for step in 1..=4 {
        let out = dir.join(format!("fault{step}.pnb"));
        // Epoch 3's checkpoint dies at `step`; the resumed run must still end as `straight`.
        let died = train_cmd(&data, &out, false)
            .env("PROPNET_FAULT_CHECKPOINT", format!("3:{step}"))
            .status()
            .unwrap();
        assert!(!died.success(), "step {step}: the fault did not fire");
        let st: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(ckpt(&out).join("state.json")).unwrap())
                .unwrap();
        let expect = if step == 4 { 3 } else { 2 };
        assert_eq!(
            st["epoch"].as_u64(),
            Some(expect),
            "step {step}: the last complete checkpoint"
        );
        assert!(train_cmd(&data, &out, true).status().unwrap().success());
        let (wb, _, sb) = snapshot(&out);
        assert_eq!(sa, sb, "step {step}: progress differs");
        assert!(
            wa.iter().zip(&wb).all(|(x, y)| x.to_bits() == y.to_bits()),
            "step {step}: weights differ"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_run_killed_at_random_points_resumes_to_the_same_state() {
    let (dir, data, whole) = setup("propnet-kill");
    let straight = dir.join("straight.pnb");

    // The same run, killed after random delays (a fixed-seed LCG over 5 %..60 % of the
    // whole run's time) and resumed until it finishes.
    let killed = dir.join("killed.pnb");
    let mut lcg: u64 = 0x2545_f491_4f6c_dd1d;
    let (mut kills, mut finished) = (0, false);
    for _ in 0..200 {
        let resume = ckpt(&killed).join("state.json").exists();
        let mut child = train_cmd(&data, &killed, resume).spawn().unwrap();
        lcg = lcg.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        let frac = 0.05 + 0.55 * ((lcg >> 11) as f64 / (1u64 << 53) as f64);
        let deadline = Instant::now() + whole.mul_f64(frac);
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                assert!(status.success(), "a resumed run failed: {status}");
                finished = true;
                break;
            }
            if Instant::now() >= deadline {
                child.kill().unwrap(); // SIGKILL
                child.wait().unwrap();
                kills += 1;
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        if finished {
            break;
        }
    }
    assert!(finished, "the run never finished");
    assert!(
        kills >= 3,
        "only {kills} kills: the test did not interrupt the run"
    );

    let (wa, oa, sa) = snapshot(&straight);
    let (wb, ob, sb) = snapshot(&killed);
    assert_eq!(sa["epoch"].as_u64(), Some(EPOCHS as u64));
    assert_eq!(sa, sb, "progress differs after {kills} kills");
    let worst = wa
        .iter()
        .zip(&wb)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    assert_eq!(wa.len(), wb.len());
    assert!(
        worst <= 1e-6,
        "weights differ by {worst} after {kills} kills"
    );
    // Adam's state files hold the same moments (the weights above depend on them) but not
    // the same bytes: burnpack's metadata differs between processes.
    assert!(!oa.is_empty() && !ob.is_empty());
    eprintln!("{kills} kills; weights equal to {worst}");
    // Only the current checkpoint's files are left (no temporaries, no stale epochs).
    let mut names: Vec<String> = std::fs::read_dir(ckpt(&killed))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            &format!("avg-e{EPOCHS}.pnb"),
            "config.json",
            "curve.png",
            &format!("last-e{EPOCHS}.pnb"),
            "last.pnb",
            &format!("optim-e{EPOCHS}.bpk"),
            "state.json"
        ],
        "checkpoint directory"
    );
    std::fs::remove_dir_all(&dir).ok();
}
