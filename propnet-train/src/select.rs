//! `propnet select`: the checkpoint-selection rule of `models/README.md` as a command.
//!
//! Each candidate blob is rolled out on every evaluation set ([`EvalSet`]: a dataset, or a
//! range of its rollouts), and scored by its **pooled** MSE, the mean over all the sets'
//! rollouts together (each set weighted by its number of rollouts). The lowest pooled score
//! wins, and with an incumbent's score ([`Selection::beat`]) only if it is lower than that.
//! Everything is checked before the first rollout: the blobs load, and every set holds the
//! rollouts it names.

use crate::error::{HostError, Result};
use crate::eval::{eval_file, EvalReport};
use crate::scene::RopeGraph;
use crate::tensors::TensorFile;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// One evaluation set: rollouts `from..from + count` of a dataset (to its end without a
/// count). Written `FILE`, `FILE:FROM` or `FILE:FROM:COUNT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EvalSet {
    /// The dataset (`states`, `attrs`, `actions` as for `propnet eval`).
    pub path: PathBuf,
    /// The first rollout.
    pub from: usize,
    /// How many rollouts (to the end of the dataset if `None`).
    pub count: Option<usize>,
}

impl FromStr for EvalSet {
    type Err = String;

    /// Parses `FILE[:FROM[:COUNT]]`. Trailing `:N` parts are read as numbers, so a file
    /// name may hold a colon as long as what follows its last colon is not a number.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let mut nums = Vec::new();
        let mut rest = s;
        while nums.len() < 2 {
            match rest.rsplit_once(':') {
                Some((head, tail))
                    if !tail.is_empty() && tail.bytes().all(|b| b.is_ascii_digit()) =>
                {
                    let n = tail
                        .parse::<usize>()
                        .map_err(|e| format!("`{s}`: `{tail}`: {e}"))?;
                    nums.push(n);
                    rest = head;
                }
                _ => break,
            }
        }
        if rest.is_empty() {
            return Err(format!(
                "`{s}`: no file name (expected FILE[:FROM[:COUNT]])"
            ));
        }
        nums.reverse();
        let (from, count) = match nums.as_slice() {
            [] => (0, None),
            [f] => (*f, None),
            [f, c] => (*f, Some(*c)),
            _ => unreachable!("at most two numbers are taken"),
        };
        if count == Some(0) {
            return Err(format!("`{s}`: a set of 0 rollouts"));
        }
        Ok(Self {
            path: rest.into(),
            from,
            count,
        })
    }
}

impl std::fmt::Display for EvalSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.path.display(), self.from)?;
        if let Some(c) = self.count {
            write!(f, ":{c}")?;
        }
        Ok(())
    }
}

/// A candidate's MSE on one set.
#[derive(Debug, Clone, PartialEq)]
pub struct SetScore {
    /// Rollouts evaluated.
    pub rollouts: usize,
    /// Mean rollout MSE.
    pub mean: f64,
    /// Median rollout MSE.
    pub median: f64,
    /// Sum of the rollout MSEs (what the pooled score adds up).
    pub sum: f64,
}

impl From<&EvalReport> for SetScore {
    fn from(r: &EvalReport) -> Self {
        Self {
            rollouts: r.mse.len(),
            mean: r.mean(),
            median: r.median(),
            sum: r.mse.iter().sum(),
        }
    }
}

/// One candidate blob's scores.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// The blob.
    pub blob: PathBuf,
    /// Its score on each set, in the order the sets were given.
    pub sets: Vec<SetScore>,
}

impl Candidate {
    /// The pooled MSE: the mean over every set's rollouts together.
    pub fn pooled(&self) -> f64 {
        let n: usize = self.sets.iter().map(|s| s.rollouts).sum();
        self.sets.iter().map(|s| s.sum).sum::<f64>() / n.max(1) as f64
    }

    /// The pooled MSE as a ranking key: a non-finite score (a diverged rollout) ranks last.
    fn key(&self) -> f64 {
        let p = self.pooled();
        if p.is_finite() {
            p
        } else {
            f64::INFINITY
        }
    }

    /// One line: the blob, each set's mean (median), and the pooled score.
    pub fn line(&self) -> String {
        let mut s = format!("{}", self.blob.display());
        for (i, x) in self.sets.iter().enumerate() {
            let _ = write!(s, " | set {i}: {:.4} ({:.4})", x.mean, x.median);
        }
        let _ = write!(s, " | pooled {:.4}", self.pooled());
        s
    }

    /// JSON: `blob`, `pooled`, and per set `rollouts`, `mse_mean`, `mse_median`.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "blob": self.blob.display().to_string(),
            "pooled": self.pooled(),
            "sets": self.sets.iter().map(|s| serde_json::json!({
                "rollouts": s.rollouts,
                "mse_mean": s.mean,
                "mse_median": s.median,
            })).collect::<Vec<_>>(),
        })
    }
}

/// Every candidate's scores, and the verdict.
#[derive(Debug, Clone)]
pub struct Selection {
    /// The sets, as given.
    pub sets: Vec<EvalSet>,
    /// The candidates, in the order given.
    pub candidates: Vec<Candidate>,
    /// The incumbent's pooled score, if any: the winner must be below it.
    pub beat: Option<f64>,
}

impl Selection {
    /// The candidates from the lowest pooled score up (ties keep the order given; a
    /// non-finite score ranks last).
    pub fn ranked(&self) -> Vec<&Candidate> {
        let mut v: Vec<&Candidate> = self.candidates.iter().collect();
        v.sort_by(|a, b| a.key().total_cmp(&b.key()));
        v
    }

    /// The lowest-scoring candidate, if its pooled score is finite and below
    /// [`Selection::beat`] (when given).
    pub fn winner(&self) -> Option<&Candidate> {
        let best = *self.ranked().first()?;
        let p = best.pooled();
        (p.is_finite() && self.beat.is_none_or(|b| p < b)).then_some(best)
    }

    /// The ranked table and the verdict, as printed by `propnet select`.
    pub fn table(&self) -> String {
        let mut s = String::new();
        for (i, set) in self.sets.iter().enumerate() {
            let _ = writeln!(s, "set {i}: {set}");
        }
        let _ = writeln!(s, "rank | pooled | blob | each set: mean (median)");
        for (r, c) in self.ranked().iter().enumerate() {
            let _ = write!(s, "{:4} | {:.4} | {}", r + 1, c.pooled(), c.blob.display());
            for x in &c.sets {
                let _ = write!(s, " | {:.4} ({:.4})", x.mean, x.median);
            }
            s.push('\n');
        }
        match (self.winner(), self.beat) {
            (Some(w), Some(b)) => {
                let _ = writeln!(
                    s,
                    "selected: {} (pooled {:.4}, below the incumbent's {b})",
                    w.blob.display(),
                    w.pooled()
                );
            }
            (Some(w), None) => {
                let _ = writeln!(
                    s,
                    "selected: {} (pooled {:.4})",
                    w.blob.display(),
                    w.pooled()
                );
            }
            (None, Some(b)) => {
                let _ = writeln!(
                    s,
                    "selected: none (no candidate is below the incumbent's {b})"
                );
            }
            (None, None) => {
                let _ = writeln!(s, "selected: none (no candidate has a finite score)");
            }
        }
        s
    }

    /// JSON: the sets, the ranked candidates, the incumbent's score and the winner's blob
    /// (`null` if none).
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "sets": self.sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
            "beat": self.beat,
            "ranked": self.ranked().iter().map(|c| c.json()).collect::<Vec<_>>(),
            "selected": self.winner().map(|w| w.blob.display().to_string()),
        })
    }
}

/// A set read into memory, its range checked.
struct LoadedSet {
    file: TensorFile,
    from: usize,
    count: usize,
}

/// Reads `set` and checks that it holds the rollouts it names (no silent truncation: a
/// range past the dataset's end is an error).
fn load_set(set: &EvalSet) -> Result<LoadedSet> {
    let file = crate::eval::read_dataset(&set.path)?;
    let states = file.get_rank("states", 4)?;
    let b = states.shape[0];
    let count = set.count.unwrap_or(b.saturating_sub(set.from));
    if set.from >= b || set.from.checked_add(count).is_none_or(|end| end > b) {
        return Err(HostError::Input(format!(
            "--set {set}: {} holds {b} rollouts",
            set.path.display()
        )));
    }
    Ok(LoadedSet {
        file,
        from: set.from,
        count,
    })
}

/// Scores every blob of `blobs` on `sets`. Checks first that every blob loads and every
/// set holds its rollouts; then scores the blobs in order, calling `each` with every
/// candidate as soon as it is scored (to print or save it before the next begins).
pub fn select(
    blobs: &[PathBuf],
    sets: &[EvalSet],
    beat: Option<f64>,
    graph: Option<RopeGraph>,
    progress: bool,
    mut each: impl FnMut(&Candidate) -> Result<()>,
) -> Result<Selection> {
    if blobs.is_empty() || sets.is_empty() {
        return Err(HostError::Input(
            "select needs at least one --model and one --set".into(),
        ));
    }
    if let Some(b) = beat.filter(|b| !b.is_finite()) {
        return Err(HostError::Input(format!("--beat {b}: not a finite score")));
    }
    let read = blobs
        .iter()
        .map(|p| crate::blobio::AlignedBlob::read(p))
        .collect::<Result<Vec<_>>>()?;
    let mut scene = None;
    let mut models = Vec::with_capacity(read.len());
    for (blob, p) in read.iter().zip(blobs) {
        let named = |e: HostError| HostError::Input(format!("{}: {e}", p.display()));
        let m = blob.model().map_err(named)?;
        let sc = crate::eval::scene_of(&m).map_err(named)?;
        if sc == crate::scene::Scene::Box {
            return Err(named(HostError::Input(
                "a latent (box) model; select ranks dynamics models by rollout MSE".into(),
            )));
        }
        if scene.is_some_and(|first| first != sc) {
            return Err(named(HostError::Input(format!(
                "a {} model among {} models",
                sc.name(),
                scene.map_or("", |s: crate::scene::Scene| s.name())
            ))));
        }
        scene = Some(sc);
        models.push(m);
    }
    let loaded = sets.iter().map(load_set).collect::<Result<Vec<_>>>()?;
    let mut candidates = Vec::with_capacity(blobs.len());
    for (model, path) in models.iter().zip(blobs) {
        let scores = loaded
            .iter()
            .map(|s| {
                eval_file(model, &s.file, s.from, Some(s.count), graph, progress)
                    .map(|r| SetScore::from(&r))
                    .map_err(|e| match e {
                        HostError::Input(m) => HostError::Input(format!("{}: {m}", path.display())),
                        e => e,
                    })
            })
            .collect::<Result<Vec<_>>>()?;
        let c = Candidate {
            blob: path.clone(),
            sets: scores,
        };
        each(&c)?;
        candidates.push(c);
    }
    Ok(Selection {
        sets: sets.to_vec(),
        candidates,
        beat,
    })
}

/// Writes the candidates scored so far as tab-separated lines (blob, pooled, then each
/// set's rollouts, mean and median), atomically, so that an interrupted selection keeps
/// what it measured.
pub fn write_tsv(path: &Path, candidates: &[Candidate]) -> Result<()> {
    let mut s = String::from("blob\tpooled");
    if let Some(c) = candidates.first() {
        for i in 0..c.sets.len() {
            let _ = write!(s, "\tset{i}_rollouts\tset{i}_mean\tset{i}_median");
        }
    }
    s.push('\n');
    for c in candidates {
        let _ = write!(s, "{}\t{}", c.blob.display(), c.pooled());
        for x in &c.sets {
            let _ = write!(s, "\t{}\t{}\t{}", x.rollouts, x.mean, x.median);
        }
        s.push('\n');
    }
    crate::blobio::write_atomic(path, s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(s: &str) -> std::result::Result<EvalSet, String> {
        s.parse()
    }

    #[test]
    fn set_specs_parse() {
        let e = |p: &str, from, count| EvalSet {
            path: p.into(),
            from,
            count,
        };
        assert_eq!(set("a.st").unwrap(), e("a.st", 0, None));
        assert_eq!(set("a.st:760").unwrap(), e("a.st", 760, None));
        assert_eq!(set("a.st:760:40").unwrap(), e("a.st", 760, Some(40)));
        assert_eq!(set("dir:x/a.st:5").unwrap(), e("dir:x/a.st", 5, None));
        assert_eq!(set("a:1:2:3").unwrap(), e("a:1", 2, Some(3)));
        assert!(set("").is_err());
        assert!(set(":5").is_err());
        assert!(set("a.st:5:0").unwrap_err().contains("0 rollouts"));
        assert!(set("a.st:99999999999999999999999").is_err());
        assert_eq!(set("a.st:760:40").unwrap().to_string(), "a.st:760:40");
    }

    fn cand(name: &str, sets: &[(usize, f64)]) -> Candidate {
        Candidate {
            blob: name.into(),
            sets: sets
                .iter()
                .map(|&(n, mean)| SetScore {
                    rollouts: n,
                    mean,
                    median: mean,
                    sum: mean * n as f64,
                })
                .collect(),
        }
    }

    #[test]
    fn pooled_weights_sets_by_rollouts_and_ranks() {
        let a = cand("a", &[(40, 37.0), (200, 37.89)]);
        assert!((a.pooled() - (40.0 * 37.0 + 200.0 * 37.89) / 240.0).abs() < 1e-12);
        let b = cand("b", &[(40, 10.0), (200, 50.0)]);
        let nan = cand("nan", &[(40, f64::NAN), (200, 1.0)]);
        let sel = Selection {
            sets: vec![],
            candidates: vec![nan, b.clone(), a.clone()],
            beat: Some(37.74),
        };
        let order: Vec<_> = sel.ranked().iter().map(|c| c.blob.clone()).collect();
        assert_eq!(order, [PathBuf::from("a"), "b".into(), "nan".into()]);
        // a's pooled score is 37.7417: not below an incumbent's 37.74, below 37.75.
        assert!(sel.winner().is_none());
        assert!(sel.table().contains("selected: none"));
        let sel = Selection {
            beat: Some(37.75),
            ..sel
        };
        assert_eq!(sel.winner().map(|c| c.blob.clone()), Some("a".into()));
        let sel = Selection { beat: None, ..sel };
        assert_eq!(sel.winner().map(|c| c.blob.clone()), Some("a".into()));
        let all_nan = Selection {
            sets: vec![],
            candidates: vec![cand("nan", &[(1, f64::INFINITY)])],
            beat: None,
        };
        assert!(
            all_nan.winner().is_none(),
            "a diverged candidate never wins"
        );
    }
}
