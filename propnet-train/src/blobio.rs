//! Blob files on the host: aligned loading (so the core reads weights in place) and
//! atomic writing (temp file + rename).

use crate::error::{HostError, Result};
use propnet_core::blob::{blob_len, parse, write_blob, Relations};
use propnet_core::{Model, ModelSpec};
use std::io::Write;
use std::path::Path;

/// Blob bytes in a 64-byte-aligned heap buffer.
#[derive(Clone)]
pub struct AlignedBlob {
    words: Vec<[u64; 8]>,
    len: usize,
}

impl AlignedBlob {
    /// Copies `bytes` into aligned storage.
    pub fn from_bytes(bytes: &[u8]) -> Self {
        let mut words = vec![[0u64; 8]; bytes.len().div_ceil(64)];
        let dst: &mut [u8] = bytemuck::cast_slice_mut(&mut words);
        dst[..bytes.len()].copy_from_slice(bytes);
        Self {
            words,
            len: bytes.len(),
        }
    }

    /// Reads a blob file.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(HostError::io_at(path))?;
        Ok(Self::from_bytes(&bytes))
    }

    /// The blob bytes.
    pub fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<[u64; 8], u8>(&self.words)[..self.len]
    }

    /// Validates the blob into a model borrowing it.
    pub fn model(&self) -> Result<Model<'_>> {
        Ok(Model::from_blob(self.bytes())?)
    }
}

/// Encodes `spec` and `weights` into blob bytes.
pub fn encode(spec: &ModelSpec, weights: &[f32]) -> Result<AlignedBlob> {
    let mut buf = vec![0u8; blob_len(spec, weights.len())?];
    let n = write_blob(spec, weights, &mut buf)?;
    buf.truncate(n);
    Ok(AlignedBlob::from_bytes(&buf))
}

/// `blob` rewritten in this build's format version ([`propnet_core::blob::FORMAT_VERSION`])
/// with `layout` recorded as the relation layout of its training graphs; the weights and
/// the rest of the spec unchanged. Refuses a blob that records another layout (a recorded
/// layout is the training's, not relabelled).
pub fn upgrade(blob: &AlignedBlob, layout: Relations) -> Result<AlignedBlob> {
    let parsed = parse(blob.bytes())?;
    let recorded = parsed.header.spec.relations;
    if recorded != Relations::Unrecorded && recorded != layout {
        return Err(HostError::Input(format!(
            "the blob records the {recorded} relation layout; it is not relabelled as {layout}"
        )));
    }
    encode(
        &parsed.header.spec.clone().with_relations(layout),
        parsed.weights,
    )
}

/// The element-wise mean of the weights of `blobs` (checkpoints of one run: weight
/// averaging), summed in order in f64; every blob must have the first one's spec.
pub fn average(blobs: &[AlignedBlob]) -> Result<AlignedBlob> {
    let first = blobs
        .first()
        .ok_or_else(|| HostError::Input("no blobs to average".into()))?;
    let head = parse(first.bytes())?;
    let mut sum = vec![0f64; head.weights.len()];
    for (i, b) in blobs.iter().enumerate() {
        let p = parse(b.bytes())?;
        if p.header.spec != head.header.spec {
            return Err(HostError::Input(format!(
                "blob {i} has another spec than blob 0 (layers, normalisation or layout): only blobs of one spec and normalisation average"
            )));
        }
        for (s, &w) in sum.iter_mut().zip(p.weights) {
            *s += w as f64;
        }
    }
    let k = blobs.len() as f64;
    let mean: Vec<f32> = sum.iter().map(|s| (s / k) as f32).collect();
    encode(&head.header.spec, &mean)
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = HostError::io_at(path);
    let dir = parent_dir(path);
    std::fs::create_dir_all(dir).map_err(io)?;
    // A temporary file with a unique name in the same directory (two writers, or a write
    // killed half way, never share or leave a name another write would take), synced before
    // the rename, then the directory synced so the rename itself is durable.
    let mut tmp = tempfile::Builder::new()
        .prefix(".propnet-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(io)?;
    tmp.write_all(bytes).map_err(io)?;
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    sync_dir(dir)
}

/// The directory holding `path` (`.` for a bare file name).
pub fn parent_dir(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// Syncs a directory, making the renames into it durable.
pub fn sync_dir(dir: &Path) -> Result<()> {
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(HostError::io_at(dir))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Scene;
    use crate::synth::{random_weights, small_spec};
    use propnet_core::ModelKind;

    #[test]
    fn upgrade_records_the_layout_and_keeps_the_weights() {
        let spec = small_spec(ModelKind::PropNet, Scene::Rope, 2)
            .unwrap()
            .with_relations(Relations::Unrecorded);
        let w = random_weights(&spec, 3);
        let old = encode(&spec, &w).unwrap();
        let new = upgrade(&old, Relations::Chain).unwrap();
        let (a, b) = (parse(old.bytes()).unwrap(), parse(new.bytes()).unwrap());
        assert_eq!(b.header.spec.relations, Relations::Chain);
        assert_eq!(a.weights, b.weights);
        assert_eq!(
            a.header.spec.clone().with_relations(Relations::Chain),
            b.header.spec
        );
        // Again with the same layout: a no-op; with another: refused.
        assert_eq!(
            upgrade(&new, Relations::Chain).unwrap().bytes(),
            new.bytes()
        );
        let err = upgrade(&new, Relations::Full).err().expect("refused");
        assert!(err.to_string().contains("chain"), "{err}");
    }

    #[test]
    fn average_is_the_mean_of_one_runs_weights() {
        let spec = small_spec(ModelKind::PropNet, Scene::Cradle, 2).unwrap();
        let (a, b) = (random_weights(&spec, 1), random_weights(&spec, 2));
        let blobs = [encode(&spec, &a).unwrap(), encode(&spec, &b).unwrap()];
        let avg = average(&blobs).unwrap();
        let w = parse(avg.bytes()).unwrap().weights.to_vec();
        let want: Vec<f32> = a
            .iter()
            .zip(&b)
            .map(|(x, y)| ((*x as f64 + *y as f64) / 2.0) as f32)
            .collect();
        assert_eq!(w, want);
        assert_eq!(parse(avg.bytes()).unwrap().header.spec, spec);
        let other = small_spec(ModelKind::PropNet, Scene::Cradle, 3).unwrap();
        let c = encode(&other, &random_weights(&other, 1)).unwrap();
        let refused = average(&[blobs[0].clone(), c]).err().expect("refused");
        assert!(refused.to_string().contains("blob 1"), "{refused}");
        assert!(average(&[]).is_err());
    }
}
