//! The weight blob: the one contract between the training host and the core.
//!
//! See the crate documentation for the byte layout. [`write_blob`] produces a blob (it
//! refuses an inconsistent spec, so every blob it writes loads), [`crate::Model::from_blob`]
//! validates one and reads its weights in place.

pub mod build;
pub mod spec;

pub use build::{PropNetShape, VanillaShape};

pub use spec::{Dims, LayerSpec, ModelKind, ModelSpec, Norm, Relations, Stat};

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// First 8 bytes of every blob.
pub const MAGIC: [u8; 8] = *b"PROPNETB";
/// The format version this build writes. Version 2 added [`ModelSpec::relations`].
pub const FORMAT_VERSION: u32 = 2;
/// The oldest format version this build reads (version 1 blobs load with
/// [`Relations::Unrecorded`]).
pub const OLDEST_VERSION: u32 = 1;
/// Bytes before the postcard header: magic, version (u32 LE), header length (u32 LE).
pub const PREFIX_LEN: usize = 16;
/// The weight section starts at a multiple of this many bytes from the blob start.
pub const WEIGHTS_ALIGN: usize = 64;

/// CRC used for the header (by postcard) and for the weight section: CRC-32/ISO-HDLC (zlib).
pub const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// The postcard-encoded header (followed by its CRC32).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// What the weights are and how they are wired.
    pub spec: ModelSpec,
    /// Number of f32 in the weight section.
    pub n_weights: u32,
    /// CRC32 of the weight section's bytes.
    pub weights_crc: u32,
}

/// The header of format version 1: [`Header`] before [`ModelSpec::relations`].
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct HeaderV1 {
    spec: SpecV1,
    n_weights: u32,
    weights_crc: u32,
}

/// [`ModelSpec`] of format version 1, field for field.
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct SpecV1 {
    kind: ModelKind,
    steps: u8,
    decoder_steps: u8,
    history: u8,
    dims: Dims,
    dt: f32,
    norm: Norm,
    mlps: heapless::Vec<u8, { spec::MAX_MLPS }>,
    layers: heapless::Vec<LayerSpec, { spec::MAX_LAYERS }>,
}

impl From<HeaderV1> for Header {
    fn from(h: HeaderV1) -> Self {
        let s = h.spec;
        Header {
            spec: ModelSpec {
                kind: s.kind,
                steps: s.steps,
                decoder_steps: s.decoder_steps,
                history: s.history,
                dims: s.dims,
                dt: s.dt,
                norm: s.norm,
                mlps: s.mlps,
                layers: s.layers,
                relations: Relations::Unrecorded,
            },
            n_weights: h.n_weights,
            weights_crc: h.weights_crc,
        }
    }
}

/// Decodes a header of this format version. Each version's decoding is a function of its
/// own (never inlined): measured on the Cortex-M4F build, this gave the lowest stack
/// high-water mark over the firmware configurations.
#[inline(never)]
fn decode(hbytes: &[u8]) -> Option<Header> {
    postcard::from_bytes_crc32(hbytes, CRC.digest()).ok()
}

/// Decodes a header of format version 1.
#[inline(never)]
fn decode_v1(hbytes: &[u8]) -> Option<Header> {
    postcard::from_bytes_crc32::<HeaderV1>(hbytes, CRC.digest())
        .ok()
        .map(Header::from)
}

/// Rounds `x` up to a multiple of [`WEIGHTS_ALIGN`].
const fn align_up(x: usize) -> usize {
    x.div_ceil(WEIGHTS_ALIGN) * WEIGHTS_ALIGN
}

fn header_size(h: &Header) -> Result<usize> {
    // postcard's CRC flavour appends the CRC as a u32 varint: at most 5 bytes.
    postcard::experimental::serialized_size(h)
        .map(|n| n + 5)
        .map_err(|_| Error::BlobSpec {
            what: "header does not serialise",
        })
}

/// Bytes [`write_blob`] needs at most for `spec` with `n_weights` weight floats (the
/// header's integers are varints, so the exact length depends on the weights' CRC).
pub fn blob_len(spec: &ModelSpec, n_weights: usize) -> Result<usize> {
    let h = Header {
        spec: spec.clone(),
        n_weights: n_weights as u32,
        weights_crc: u32::MAX,
    };
    Ok(align_up(PREFIX_LEN + header_size(&h)?) + 4 * n_weights)
}

/// Writes a blob for `spec` and `weights` (every layer's `W (n_in, n_out)` then `b (n_out)`,
/// in layer-table order) into `out`; returns the bytes written. Refuses a spec that would not
/// load, and weights that are not finite.
pub fn write_blob(spec: &ModelSpec, weights: &[f32], out: &mut [u8]) -> Result<usize> {
    let expected = spec.validate()?;
    if expected != weights.len() {
        return Err(Error::BlobWeightCount {
            expected,
            found: weights.len(),
        });
    }
    if weights.iter().any(|w| !w.is_finite()) {
        return Err(Error::BlobNotFinite { what: "weights" });
    }
    let n = u32::try_from(weights.len()).map_err(|_| Error::BlobSpec {
        what: "too many weights",
    })?;
    let mut digest = CRC.digest();
    for w in weights {
        digest.update(&w.to_le_bytes());
    }
    let h = Header {
        spec: spec.clone(),
        n_weights: n,
        weights_crc: digest.finalize(),
    };
    let max = align_up(PREFIX_LEN + header_size(&h)?) + 4 * weights.len();
    if out.len() < max {
        return Err(Error::BlobBufferTooSmall {
            need: max,
            have: out.len(),
        });
    }
    let hl = postcard::to_slice_crc32(&h, &mut out[PREFIX_LEN..max], CRC.digest())
        .map_err(|_| Error::BlobSpec {
            what: "header does not serialise",
        })?
        .len();
    let off = align_up(PREFIX_LEN + hl);
    let need = off + 4 * weights.len();
    out[..8].copy_from_slice(&MAGIC);
    out[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    out[12..16].copy_from_slice(&(hl as u32).to_le_bytes());
    out[PREFIX_LEN + hl..off].fill(0);
    for (dst, w) in out[off..need].chunks_exact_mut(4).zip(weights) {
        dst.copy_from_slice(&w.to_le_bytes());
    }
    Ok(need)
}

/// A validated blob: its header and its weights, borrowed in place.
#[derive(Debug, Clone)]
pub struct Parsed<'a> {
    /// The decoded header.
    pub header: Header,
    /// The weight section as f32, pointing into the blob bytes.
    pub weights: &'a [f32],
}

/// Checks magic, version ([`OLDEST_VERSION`] to [`FORMAT_VERSION`]), header CRC, length,
/// weight CRC, alignment and the spec; never panics, whatever the bytes.
pub fn parse(bytes: &[u8]) -> Result<Parsed<'_>> {
    if bytes.len() < PREFIX_LEN {
        return Err(Error::BlobTooShort {
            need: PREFIX_LEN,
            have: bytes.len(),
        });
    }
    if bytes[..8] != MAGIC {
        return Err(Error::BlobBadMagic);
    }
    let word = |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    let version = word(8);
    if !(OLDEST_VERSION..=FORMAT_VERSION).contains(&version) {
        return Err(Error::BlobVersion {
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    let hl = word(12) as usize;
    let hend = PREFIX_LEN.checked_add(hl).ok_or(Error::BlobHeaderCorrupt)?;
    if bytes.len() < hend {
        return Err(Error::BlobTooShort {
            need: hend,
            have: bytes.len(),
        });
    }
    let hbytes = &bytes[PREFIX_LEN..hend];
    let header = if version == 1 {
        decode_v1(hbytes)
    } else {
        decode(hbytes)
    }
    .ok_or(Error::BlobHeaderCorrupt)?;
    let off = align_up(hend);
    let need = (header.n_weights as usize)
        .checked_mul(4)
        .and_then(|w| w.checked_add(off))
        .ok_or(Error::BlobHeaderCorrupt)?;
    if bytes.len() < need {
        return Err(Error::BlobTooShort {
            need,
            have: bytes.len(),
        });
    }
    if bytes.len() > need {
        return Err(Error::BlobTrailingBytes {
            expected: need,
            found: bytes.len(),
        });
    }
    let wbytes = &bytes[off..need];
    let found = CRC.checksum(wbytes);
    if found != header.weights_crc {
        return Err(Error::BlobWeightsCrc {
            expected: header.weights_crc,
            found,
        });
    }
    let expected = header.spec.validate()?;
    if expected != header.n_weights as usize {
        return Err(Error::BlobWeightCount {
            expected,
            found: header.n_weights as usize,
        });
    }
    if cfg!(target_endian = "big") {
        return Err(Error::BlobSpec {
            what: "big-endian targets are not supported",
        });
    }
    let weights: &[f32] = bytemuck::try_cast_slice(wbytes).map_err(|_| Error::BlobMisaligned {
        misalignment: wbytes.as_ptr() as usize % 4,
    })?;
    if weights.iter().any(|w| !w.is_finite()) {
        return Err(Error::BlobNotFinite { what: "weights" });
    }
    Ok(Parsed { header, weights })
}

/// Embeds a blob file with 64-byte alignment, as a `&'static [u8]` that
/// [`crate::Model::from_blob`] can read in place (from flash on an MCU).
#[macro_export]
macro_rules! include_blob {
    ($path:expr) => {{
        #[repr(C, align(64))]
        struct Aligned<T: ?Sized>(T);
        static ALIGNED: &Aligned<[u8]> = &Aligned(*include_bytes!($path));
        &ALIGNED.0
    }};
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blob::build::PropNetShape;
    use heapless::Vec as HVec;

    fn tiny_spec() -> ModelSpec {
        let unit = Stat {
            mean: 0.0,
            std: 1.0,
        };
        let norm = Norm {
            attr: HVec::from_slice(&[unit]).unwrap(),
            state: HVec::from_slice(&[unit; 4]).unwrap(),
            action: HVec::new(),
        };
        let dims = Dims {
            attr: 1,
            state: 4,
            action: 0,
            rel_attr: 1,
            pos: 2,
        };
        let shape = PropNetShape {
            obj_enc: &[3],
            rel_enc: &[4],
            effect: 3,
            predictor: &[],
        };
        ModelSpec::propnet(dims, norm, 0.01, 2, &shape).unwrap()
    }

    #[repr(C, align(64))]
    struct Buf([u8; 4096]);

    fn tiny_blob(buf: &mut Buf) -> usize {
        let spec = tiny_spec();
        let n = spec.validate().unwrap();
        let mut w = [0f32; 512];
        for (i, v) in w.iter_mut().enumerate() {
            *v = i as f32 * 1e-3;
        }
        write_blob(&spec, &w[..n], &mut buf.0).unwrap()
    }

    #[test]
    fn round_trip_and_typed_errors() {
        let mut buf = Buf([0; 4096]);
        let len = tiny_blob(&mut buf);
        let ok = &buf.0[..len];
        assert!(parse(ok).is_ok());
        assert_eq!(
            parse(&ok[..3]).unwrap_err(),
            Error::BlobTooShort {
                need: PREFIX_LEN,
                have: 3
            }
        );
        assert!(matches!(
            parse(&ok[..len - 1]),
            Err(Error::BlobTooShort { .. })
        ));
        let mut bad = Buf([0; 4096]);
        bad.0[..len].copy_from_slice(ok);
        bad.0[0] = b'X';
        assert_eq!(parse(&bad.0[..len]).unwrap_err(), Error::BlobBadMagic);
        bad.0[..len].copy_from_slice(ok);
        bad.0[8] = 9;
        assert_eq!(
            parse(&bad.0[..len]).unwrap_err(),
            Error::BlobVersion {
                found: 9,
                supported: FORMAT_VERSION
            }
        );
        bad.0[..len].copy_from_slice(ok);
        bad.0[PREFIX_LEN + 2] ^= 0x10;
        assert_eq!(parse(&bad.0[..len]).unwrap_err(), Error::BlobHeaderCorrupt);
        bad.0[..len].copy_from_slice(ok);
        bad.0[len - 2] ^= 0x01;
        assert!(matches!(
            parse(&bad.0[..len]),
            Err(Error::BlobWeightsCrc { .. })
        ));
        assert!(matches!(
            parse(&buf.0[..len + 4]),
            Err(Error::BlobTrailingBytes { .. })
        ));
    }

    /// Regression: `blob_len` once assumed a zero CRC, whose varint is shorter than most.
    #[test]
    fn blob_len_is_enough_for_every_crc() {
        let spec = tiny_spec();
        let n = spec.validate().unwrap();
        let need = blob_len(&spec, n).unwrap();
        let mut buf = Buf([0; 4096]);
        for seed in 0..64u32 {
            let mut w = [0f32; 512];
            for (i, v) in w.iter_mut().enumerate() {
                *v = (i as u32 ^ seed) as f32 * 1e-3;
            }
            let len = write_blob(&spec, &w[..n], &mut buf.0[..need]).unwrap();
            assert!(len <= need);
            assert!(parse(&buf.0[..len]).is_ok());
        }
    }

    /// A version 1 blob of `tiny_spec` (as the version 1 writer made them).
    fn tiny_blob_v1(buf: &mut Buf) -> usize {
        let len = tiny_blob(buf);
        let v2 = parse(&buf.0[..len]).unwrap();
        let (n, weights): (usize, HVec<f32, 512>) =
            (v2.weights.len(), HVec::from_slice(v2.weights).unwrap());
        let s = v2.header.spec.clone();
        let h = HeaderV1 {
            spec: SpecV1 {
                kind: s.kind,
                steps: s.steps,
                decoder_steps: s.decoder_steps,
                history: s.history,
                dims: s.dims,
                dt: s.dt,
                norm: s.norm,
                mlps: s.mlps,
                layers: s.layers,
            },
            n_weights: n as u32,
            weights_crc: v2.header.weights_crc,
        };
        buf.0.fill(0);
        let hl = postcard::to_slice_crc32(&h, &mut buf.0[PREFIX_LEN..], CRC.digest())
            .unwrap()
            .len();
        let off = align_up(PREFIX_LEN + hl);
        buf.0[..8].copy_from_slice(&MAGIC);
        buf.0[8..12].copy_from_slice(&1u32.to_le_bytes());
        buf.0[12..16].copy_from_slice(&(hl as u32).to_le_bytes());
        for (dst, w) in buf.0[off..off + 4 * n].chunks_exact_mut(4).zip(&weights) {
            dst.copy_from_slice(&w.to_le_bytes());
        }
        off + 4 * n
    }

    #[test]
    fn version_1_blobs_load_with_unrecorded_relations() {
        let mut v2 = Buf([0; 4096]);
        let len2 = tiny_blob(&mut v2);
        let mut v1 = Buf([0; 4096]);
        let len1 = tiny_blob_v1(&mut v1);
        assert_eq!(v1.0[8], 1);
        let (a, b) = (parse(&v1.0[..len1]).unwrap(), parse(&v2.0[..len2]).unwrap());
        assert_eq!(a.header.spec.relations, Relations::Unrecorded);
        assert_eq!(b.header.spec.relations, Relations::Full);
        assert_eq!(a.weights, b.weights);
        assert_eq!(
            a.header.spec.clone().with_relations(Relations::Full),
            b.header.spec
        );
        // A version 2 header read as version 1 (and the reverse) is corrupt, not misread.
        v1.0[8] = 2;
        assert_eq!(parse(&v1.0[..len1]).unwrap_err(), Error::BlobHeaderCorrupt);
        v2.0[8] = 1;
        assert_eq!(parse(&v2.0[..len2]).unwrap_err(), Error::BlobHeaderCorrupt);
        v2.0[8] = 0;
        assert!(matches!(
            parse(&v2.0[..len2]),
            Err(Error::BlobVersion { found: 0, .. })
        ));
    }

    #[test]
    fn the_relation_layout_round_trips() {
        for r in [Relations::Unrecorded, Relations::Full, Relations::Chain] {
            let spec = tiny_spec().with_relations(r);
            let n = spec.validate().unwrap();
            let mut buf = Buf([0; 4096]);
            let len = write_blob(&spec, &[0.5; 512][..n], &mut buf.0).unwrap();
            assert_eq!(parse(&buf.0[..len]).unwrap().header.spec.relations, r);
        }
    }

    #[test]
    fn misaligned_weights_are_refused() {
        let mut buf = Buf([0; 4096]);
        let len = tiny_blob(&mut buf);
        let mut shifted = Buf([0; 4096]);
        shifted.0[1..len + 1].copy_from_slice(&buf.0[..len]);
        assert_eq!(
            parse(&shifted.0[1..len + 1]).unwrap_err(),
            Error::BlobMisaligned { misalignment: 1 }
        );
    }

    #[test]
    fn writer_refuses_inconsistent_specs() {
        let mut spec = tiny_spec();
        spec.layers[0].n_in += 1;
        let mut out = [0u8; 64];
        assert!(matches!(
            write_blob(&spec, &[], &mut out),
            Err(Error::BlobShape { layer: 0, .. })
        ));
        let spec = tiny_spec();
        assert!(matches!(
            write_blob(&spec, &[0.0; 3], &mut out),
            Err(Error::BlobWeightCount { .. })
        ));
        let mut spec = tiny_spec();
        spec.norm.state[0].std = 0.0;
        assert!(matches!(spec.validate(), Err(Error::BlobNotFinite { .. })));
    }
}
