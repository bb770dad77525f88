//! `cargo fuzz run json_message`: see `dpdata_ingest::hostile::json_message` for the input layout.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::json_message(data);
});
