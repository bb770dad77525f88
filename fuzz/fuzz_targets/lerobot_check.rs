//! `cargo fuzz run lerobot_check`: `dpdata check` over the LeRobot template with one file replaced
//! (see `dpdata_ingest::hostile::lerobot_check` for the input layout).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::lerobot_check(data);
});
