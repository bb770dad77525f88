//! `cargo fuzz run definition`: see `dpdata_ingest::hostile::definition` for the input layout.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::definition(data);
});
