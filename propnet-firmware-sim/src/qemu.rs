//! Firmware in the loop: the rope or cradle controller inside the Cortex-M4F firmware under
//! QEMU (`firmware/`, built with `PROPNET_FW_MODE=loop`), linked to the fault bench over two
//! named pipes that the firmware opens by semihosting. The bench sends the episode's task
//! ([`rope_task`], [`cradle_task`]), then each tick the (faulted) reading and whether the
//! tick overruns; the firmware answers with its command's bits ([`Wire`]), its flags, the
//! cycles its M4 clock gave the overrun check (`propnet_tasks::clock`, the bench's) and the
//! tick's instructions (QEMU `-icount shift=0`). A firmware that dies is an error with QEMU's exit status and its output; one
//! that stops answering is killed after [`TICK_TIMEOUT`].

use crate::SimError;
use propnet_tasks::cradle::CradleCommand;
use propnet_tasks::rope::RopeGoal;
use propnet_tasks::tick::{Flags, Reading};
use std::fmt::Write as _;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::time::Duration;

/// The longest a tick may take under QEMU before the firmware counts as hung.
pub const TICK_TIMEOUT: Duration = Duration::from_secs(120);

/// The controller a loop firmware runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoopTask {
    /// The rope MPC of the microcontroller configuration (`McuRopeMpc`).
    Rope,
    /// The cradle's release-angle planner of the microcontroller configuration
    /// (`McuCradlePolicy`).
    Cradle,
}

impl LoopTask {
    /// The firmware's `PROPNET_FW_TASK`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rope => "rope",
            Self::Cradle => "cradle",
        }
    }
}

/// A command as it crosses the link: 32-bit words (a float as its bits).
pub trait Wire: Sized {
    /// The command's words.
    fn to_words(&self) -> Vec<u32>;
    /// The command of `words` (`None`: not one).
    fn from_words(words: &[u32]) -> Option<Self>;
}

/// The rope's impulses on its two controlled masses: four floats.
impl Wire for [[f32; 2]; 2] {
    fn to_words(&self) -> Vec<u32> {
        self.as_flattened().iter().map(|v| v.to_bits()).collect()
    }
    fn from_words(w: &[u32]) -> Option<Self> {
        let &[a, b, c, d] = w else { return None };
        let f = f32::from_bits;
        Some([[f(a), f(b)], [f(c), f(d)]])
    }
}

/// The cradle's holding angle (a float) and release (0 or 1).
impl Wire for CradleCommand {
    fn to_words(&self) -> Vec<u32> {
        vec![self.hold_deg.to_bits(), self.release as u32]
    }
    fn from_words(w: &[u32]) -> Option<Self> {
        match *w {
            [h, r @ (0 | 1)] => Some(Self {
                hold_deg: f32::from_bits(h),
                release: r == 1,
            }),
            _ => None,
        }
    }
}

/// What the firmware answered for one tick.
#[derive(Clone, Debug, PartialEq)]
pub struct Reply {
    /// The command's flags.
    pub flags: Flags,
    /// The cycles the firmware's M4 clock gave the overrun check (plus the budget when the
    /// bench injected an overrun); `None` when the check did not run.
    pub clock: Option<u64>,
    /// Instructions the tick executed.
    pub instructions: u64,
    /// The command ([`Wire`]).
    pub words: Vec<u32>,
}

/// The firmware directory of this crate.
pub fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware")
}

/// `qemu-system-arm` as the firmware runs under it: the STM32F405 board (`netduinoplus2`,
/// Cortex-M4), semihosting, and one instruction per virtual clock tick (`-icount shift=0`);
/// the caller adds `-kernel ELF` (and any logging).
pub fn qemu_system() -> Command {
    let mut c = Command::new("qemu-system-arm");
    c.args([
        "-cpu",
        "cortex-m4",
        "-machine",
        "netduinoplus2",
        "-nographic",
    ])
    .args(["-semihosting-config", "enable=on,target=native"])
    .args(["-icount", "shift=0"]);
    c
}

/// Builds the closed-loop firmware of `task` embedding `blob` (a file); returns the ELF's
/// path. Its own target directory per task, so that the bench build's is left as it is.
pub fn build(blob: &Path, task: LoopTask) -> Result<PathBuf, SimError> {
    let dir = firmware_dir();
    let target = dir.join(match task {
        LoopTask::Rope => "target/loop",
        LoopTask::Cradle => "target/loop-cradle",
    });
    let blob = std::fs::canonicalize(blob)
        .map_err(|e| SimError::FirmwareStart(format!("{}: {e}", blob.display())))?;
    // Made here, so that two builds into a new target directory (tests run in parallel) do
    // not race: cargo creates a missing one through a temporary directory and a rename,
    // which fails for the second of two concurrent builds.
    std::fs::create_dir_all(&target)
        .map_err(|e| SimError::FirmwareStart(format!("{}: {e}", target.display())))?;
    let out = Command::new("cargo")
        .args(["build", "--release", "-q"])
        .current_dir(&dir)
        .env("PROPNET_FW_TASK", task.name())
        .env("PROPNET_FW_MODE", "loop")
        .env("PROPNET_FW_BLOB", &blob)
        .env("CARGO_TARGET_DIR", &target)
        .env_remove("RUSTFLAGS")
        .output()
        .map_err(|e| SimError::FirmwareStart(format!("cargo: {e}")))?;
    if !out.status.success() {
        return Err(SimError::FirmwareStart(format!(
            "cargo build in {} ({}):\n{}",
            dir.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    Ok(target.join("thumbv7em-none-eabihf/release/propnet-firmware"))
}

/// A running firmware and its link.
pub struct Qemu {
    child: Child,
    to: std::fs::File,
    from: Receiver<std::io::Result<String>>,
    _dir: tempfile::TempDir,
    tick: usize,
}

fn hex(v: f32) -> String {
    format!("{:08x}", v.to_bits())
}

/// The rope firmware's task line: `T <masses> <iters> <lr> <budget> <r0> <r1> <goal x y
/// ...>`, the MPC's Adam iterations and learning rate, the tick budget in instructions, the
/// cylinders' radii and the goal.
pub fn rope_task(task: &RopeGoal, iters: usize, lr: f32, budget: u64) -> String {
    let mut line = format!(
        "T {} {} {} {budget} {} {}",
        task.masses,
        iters,
        hex(lr),
        hex(task.cyl_radius[0]),
        hex(task.cyl_radius[1])
    );
    for g in &task.goal[..task.masses.min(task.goal.len())] {
        let _ = write!(line, " {} {}", hex(g[0]), hex(g[1]));
    }
    line
}

/// The cradle firmware's task line: `T <target> <start> <lr> <release_after> <budget>`, the
/// right ball's target height, the starting angle and Adam's learning rate (radians), the
/// planning ticks before release and the tick budget in instructions.
pub fn cradle_task(
    target: f32,
    start_rad: f32,
    lr: f32,
    release_after: usize,
    budget: u64,
) -> String {
    format!(
        "T {} {} {} {release_after} {budget}",
        hex(target),
        hex(start_rad),
        hex(lr)
    )
}

impl Qemu {
    /// Starts `elf` under QEMU (`netduinoplus2`, `-icount shift=0`) and sends the episode's
    /// task line ([`rope_task`], [`cradle_task`]).
    pub fn start(elf: &Path, task: &str) -> Result<Self, SimError> {
        let dir = tempfile::tempdir().map_err(|e| SimError::FirmwareStart(e.to_string()))?;
        for name in ["to-firmware", "from-firmware"] {
            let p = dir.path().join(name);
            let st = Command::new("mkfifo")
                .arg(&p)
                .status()
                .map_err(|e| SimError::FirmwareStart(format!("mkfifo: {e}")))?;
            if !st.success() {
                return Err(SimError::FirmwareStart(format!(
                    "mkfifo {}: {st}",
                    p.display()
                )));
            }
        }
        let mut child = qemu_system()
            .arg("-kernel")
            .arg(elf)
            .current_dir(dir.path())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| SimError::FirmwareStart(format!("qemu-system-arm: {e}")))?;
        // The firmware opens its reading end first; opening ours blocks until it does, so
        // a firmware that dies before is seen by a thread that can time out.
        let (tx, rx) = channel();
        let from_path = dir.path().join("from-firmware");
        let to_path = dir.path().join("to-firmware");
        let opener =
            std::thread::spawn(move || std::fs::OpenOptions::new().write(true).open(to_path));
        let to = loop {
            if opener.is_finished() {
                break opener
                    .join()
                    .map_err(|_| SimError::FirmwareStart("pipe opener panicked".into()))?
                    .map_err(|e| SimError::FirmwareStart(format!("to-firmware: {e}")))?;
            }
            if let Ok(Some(st)) = child.try_wait() {
                return Err(died(&mut child, st.to_string()));
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        std::thread::spawn(move || {
            let f = match std::fs::File::open(from_path) {
                Ok(f) => f,
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            };
            for line in BufReader::new(f).lines() {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        let mut q = Self {
            child,
            to,
            from: rx,
            _dir: dir,
            tick: 0,
        };
        match q.exchange(task)?.as_str() {
            "ok" => Ok(q),
            other => Err(SimError::FirmwareProtocol(format!(
                "to the task: {other:?}"
            ))),
        }
    }

    /// Sends a line, returns the answer.
    fn exchange(&mut self, line: &str) -> Result<String, SimError> {
        if writeln!(self.to, "{line}")
            .and_then(|()| self.to.flush())
            .is_err()
        {
            return Err(self.dead());
        }
        match self.from.recv_timeout(TICK_TIMEOUT) {
            Ok(Ok(s)) => Ok(s),
            Ok(Err(_)) | Err(RecvTimeoutError::Disconnected) => Err(self.dead()),
            Err(RecvTimeoutError::Timeout) => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                Err(SimError::FirmwareHung(self.tick))
            }
        }
    }

    /// The error of a firmware that closed the link: its exit status and output.
    fn dead(&mut self) -> SimError {
        let st = match self.child.wait_timeout_or_kill() {
            Some(st) => st.to_string(),
            None => "still running; killed".into(),
        };
        died(&mut self.child, st)
    }

    /// One tick: the reading (`None`: none arrived), and whether the bench injects an
    /// overrun.
    pub fn tick(&mut self, reading: Option<&Reading>, overrun: bool) -> Result<Reply, SimError> {
        let o = overrun as u8;
        let line = match reading {
            None => format!("D {o}"),
            Some(r) => {
                let mut s = format!("R {} {o} {}", r.seq, r.rows().len());
                for row in r.rows() {
                    for v in &row[..4] {
                        let _ = write!(s, " {}", hex(*v));
                    }
                }
                s
            }
        };
        let ans = self.exchange(&line)?;
        self.tick += 1;
        parse_reply(&ans).ok_or(SimError::FirmwareProtocol(ans))
    }

    /// Ends the episode: the firmware exits with status 0, or the error says how it ended.
    pub fn finish(mut self) -> Result<(), SimError> {
        let _ = writeln!(self.to, "Q").and_then(|()| self.to.flush());
        match self.child.wait_timeout_or_kill() {
            Some(st) if st.success() => Ok(()),
            Some(st) => Err(died(&mut self.child, st.to_string())),
            None => Err(died(&mut self.child, "did not exit; killed".into())),
        }
    }
}

/// Parses `C <flags> <clock|-> <instructions> <word> ...` (at least one word, in hex).
fn parse_reply(s: &str) -> Option<Reply> {
    let mut t = s.split_ascii_whitespace();
    if t.next()? != "C" {
        return None;
    }
    let flags = Flags(t.next()?.parse().ok()?);
    let clock = match t.next()? {
        "-" => None,
        c => Some(c.parse().ok()?),
    };
    let instructions = t.next()?.parse().ok()?;
    let words = t
        .map(|w| u32::from_str_radix(w, 16).ok())
        .collect::<Option<Vec<u32>>>()?;
    if words.is_empty() {
        return None;
    }
    Some(Reply {
        flags,
        clock,
        instructions,
        words,
    })
}

/// A firmware that ended: its status, and what it printed.
fn died(child: &mut Child, status: String) -> SimError {
    let mut out = String::new();
    if let Some(mut s) = child.stdout.take() {
        let _ = std::io::Read::read_to_string(&mut s, &mut out);
    }
    if let Some(mut s) = child.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut s, &mut out);
    }
    SimError::FirmwareDied(format!("QEMU exit status {status}; output:\n{out}"))
}

/// Waiting for a child with a deadline.
trait WaitTimeout {
    /// The exit status within 10 s, else `None` after killing it.
    fn wait_timeout_or_kill(&mut self) -> Option<std::process::ExitStatus>;
}

impl WaitTimeout for Child {
    fn wait_timeout_or_kill(&mut self) -> Option<std::process::ExitStatus> {
        for _ in 0..1000 {
            if let Ok(Some(st)) = self.try_wait() {
                return Some(st);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.kill();
        let _ = self.wait();
        None
    }
}

impl Drop for Qemu {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replies_parse_and_refuse_garbage() {
        let r = parse_reply("C 16 3360001 2953270 c2200000 42200000 00000000 80000000").unwrap();
        assert_eq!(r.flags, Flags::OVERRUN);
        assert_eq!(r.clock, Some(3_360_001));
        assert_eq!(r.instructions, 2_953_270);
        let a = <[[f32; 2]; 2]>::from_words(&r.words).unwrap();
        assert_eq!(
            a.map(|r| r.map(f32::to_bits)),
            [[-40f32, 40.0], [0.0, -0.0]].map(|r| r.map(f32::to_bits))
        );
        assert_eq!(a.to_words(), r.words);
        assert_eq!(parse_reply("C 1 - 47 0 0 0 0").unwrap().clock, None);
        for bad in [
            "",
            "X 0 - 1 0 0 0 0",
            "C 0 - 1",
            "C z - 1 0 0 0 0",
            "C 0 - 1 0 g",
        ] {
            assert!(parse_reply(bad).is_none(), "{bad:?}");
        }
        // A rope command is four words, a cradle command two, its release 0 or 1.
        assert!(<[[f32; 2]; 2]>::from_words(&[0, 0, 0]).is_none());
        let c = CradleCommand::from_words(&parse_reply("C 0 5 9 42340000 1").unwrap().words);
        assert_eq!(
            c,
            Some(CradleCommand {
                hold_deg: 45.0,
                release: true
            })
        );
        assert_eq!(c.unwrap().to_words(), vec![0x4234_0000, 1]);
        assert!(CradleCommand::from_words(&[0x4234_0000, 2]).is_none());
        assert!(CradleCommand::from_words(&[0x4234_0000]).is_none());
    }
}
