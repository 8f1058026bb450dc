//! Fuzzes the spec validation behind the header CRC: the header CRC is recomputed before
//! loading, so header mutations reach `ModelSpec::validate` and the engine instead of
//! stopping at the checksum. (Weight-byte mutations stop at the weight CRC, which the
//! header holds; `blob_loader` covers those.)
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "../../tests/src/exercise.rs"]
mod exercise;

fuzz_target!(|data: &[u8]| {
    let _ = exercise::exercise_blob(data, true);
});
