//! Finished control episodes kept in a file, so that a long control run that is killed
//! resumes where it stopped (`propnet control --cache FILE`).
//!
//! One JSON line per finished episode: `{"key": ..., "mse": ..., "seconds_per_step": ...,
//! "frames": ...}`. The key names everything the episode's result depends on: the
//! controller (a blob's or policy's SHA-256, PD's gains), the task's settings, the
//! condition, the episode's index and rope length. An episode runs to the same bits on
//! every run, so a cached result is the result a fresh run would give (its time per step is
//! the one measured when it ran). Each line is written and synced before the episode counts
//! as done; a line cut short by a kill is dropped when the file is opened again.

use crate::error::{HostError, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// One finished episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// What the result depends on.
    pub key: String,
    /// The episode's metric (the rope's final goal MSE).
    pub mse: f64,
    /// The controller's time per step (s).
    pub seconds_per_step: f64,
    /// The episode's frames, where they were recorded (for an animation).
    pub frames: Option<Vec<Vec<[f64; 2]>>>,
    /// A model's MPC: how far the radius attributes it gave the model were from the
    /// episode's at its end (mean |given / true - 1|); absent in lines written before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_error: Option<f64>,
}

/// The episodes of a file, and the file to add to (none: nothing is kept).
pub struct EpisodeCache {
    file: Option<(PathBuf, Mutex<std::fs::File>)>,
    done: HashMap<String, Entry>,
}

impl EpisodeCache {
    /// A cache that keeps nothing.
    pub fn none() -> Self {
        Self {
            file: None,
            done: HashMap::new(),
        }
    }

    /// Opens (or creates) `path`: reads its complete lines and cuts off a last line that a
    /// kill left unfinished. A complete line that is not an entry is an error.
    pub fn open(path: &Path) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(HostError::io_at(dir))?;
        }
        let text = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(HostError::io_at(path)(e)),
        };
        // Only the lines that end in a newline were finished.
        let complete = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let mut done = HashMap::new();
        for (n, line) in text[..complete].split(|&b| b == b'\n').enumerate() {
            if line.is_empty() {
                continue;
            }
            let e: Entry = serde_json::from_slice(line)
                .map_err(|e| HostError::Input(format!("{} line {}: {e}", path.display(), n + 1)))?;
            done.insert(e.key.clone(), e);
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(HostError::io_at(path))?;
        if complete < text.len() {
            file.set_len(complete as u64)
                .map_err(HostError::io_at(path))?;
        }
        Ok(Self {
            file: Some((path.to_path_buf(), Mutex::new(file))),
            done,
        })
    }

    /// The finished episode of `key`, if there is one.
    pub fn get(&self, key: &str) -> Option<&Entry> {
        self.done.get(key)
    }

    /// The number of finished episodes read when the file was opened.
    pub fn len(&self) -> usize {
        self.done.len()
    }

    /// Whether none was.
    pub fn is_empty(&self) -> bool {
        self.done.is_empty()
    }

    /// Adds `entry` to the file (one line, synced).
    pub fn put(&self, entry: &Entry) -> Result<()> {
        let Some((path, file)) = &self.file else {
            return Ok(());
        };
        let mut line = serde_json::to_vec(entry)
            .map_err(|e| HostError::Input(format!("{}: {e}", path.display())))?;
        line.push(b'\n');
        let mut f = file
            .lock()
            .map_err(|_| HostError::Input(format!("{}: a writer panicked", path.display())))?;
        f.write_all(&line).map_err(HostError::io_at(path))?;
        f.sync_data().map_err(HostError::io_at(path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(key: &str, mse: f64) -> Entry {
        Entry {
            key: key.into(),
            mse,
            seconds_per_step: 0.25,
            frames: Some(vec![vec![[0.1, -2.0 / 3.0]]]),
            radius_error: (mse > 1.0).then_some(mse / 3.0),
        }
    }

    #[test]
    fn entries_come_back_bit_for_bit_and_a_cut_line_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/episodes.jsonl");
        let c = EpisodeCache::open(&path).unwrap();
        assert!(c.is_empty());
        let (a, b) = (entry("a", 1.0 / 3.0), entry("b", 1e-300));
        c.put(&a).unwrap();
        c.put(&b).unwrap();
        drop(c);
        // A kill in the middle of a third line.
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        f.write_all(br#"{"key":"c","mse":0.5,"sec"#).unwrap();
        drop(f);
        let c = EpisodeCache::open(&path).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c.get("a"), Some(&a));
        assert_eq!(c.get("b").map(|e| e.mse.to_bits()), Some(b.mse.to_bits()));
        assert!(c.get("c").is_none());
        // The cut line is gone: the next entry is a line of its own.
        let d = entry("d", 2.0);
        c.put(&d).unwrap();
        drop(c);
        let c = EpisodeCache::open(&path).unwrap();
        assert_eq!(c.len(), 3);
        assert_eq!(c.get("d"), Some(&d));
    }

    #[test]
    fn a_complete_line_that_is_not_an_entry_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episodes.jsonl");
        std::fs::write(&path, "{\"key\":\"a\"}\n").unwrap();
        assert!(matches!(
            EpisodeCache::open(&path),
            Err(HostError::Input(_))
        ));
    }
}
