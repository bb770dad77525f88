//! `cargo fuzz run mcap`: see `dpdata_ingest::hostile::mcap` for the input layout.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::mcap(data);
});
