//! `cargo fuzz run zarr`: see `dpdata_ingest::hostile::zarr` for the input layout.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = dpdata_ingest::hostile::zarr(data);
});
