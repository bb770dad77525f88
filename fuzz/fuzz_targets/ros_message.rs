//! `cargo fuzz run ros_message`: see `dpdata_ingest::hostile::ros_message` for the input layout.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::ros_message(data);
});
