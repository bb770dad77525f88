//! `cargo fuzz run lerobot`: see `dpdata_ingest::hostile::lerobot` for the input layout.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::lerobot(data);
});
