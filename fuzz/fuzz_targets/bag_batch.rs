//! `cargo fuzz run bag_batch`: see `dpdata_ingest::hostile::bag_batch` for the input layout.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::bag_batch(data);
});
