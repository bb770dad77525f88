//! `cargo fuzz run config`: a `dpdata.toml` parsed, validated and planned against the LeRobot
//! template (see `dpdata_ingest::hostile::config`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::config(data);
});
