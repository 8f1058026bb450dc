//! Fuzzes the blob loader: any bytes must give a model or a typed error, and a model that
//! loads must bind and run every call (or refuse) without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "../../tests/src/exercise.rs"]
mod exercise;

fuzz_target!(|data: &[u8]| {
    let _ = exercise::exercise_blob(data, false);
});
