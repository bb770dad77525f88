//! `cargo fuzz run serve_request`: bytes read as `dpdata serve` reads its stdin (lines of at most
//! 16 MiB), each line parsed as a request to an image run (a 2-value state, one 64x64x3 camera,
//! To 2; see `dpdata_train::eval::protocol`). The seeds are the smoke run's (`tests/it/hostile.rs`).
#![no_main]

use dpdata_schemas::chunk::ObsPart;
use dpdata_train::eval::protocol::{next_line, Inputs, Request};
use dpdata_train::nn::vision::CameraInput;
use dpdata_train::nn::vision::EncoderKind;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let features = [ObsPart {
        name: "observation.state".into(),
        dim: 2,
        offset: 0,
    }];
    let cameras = [CameraInput {
        name: "observation.image".into(),
        frame: [64, 64, 3],
        encoder: EncoderKind::Small.config(64, 64, 3),
    }];
    let inputs = Inputs {
        obs_horizon: 2,
        features: &features,
        cameras: &cameras,
    };
    let mut reader = std::io::Cursor::new(data);
    let mut line = Vec::new();
    while let Ok(Some(whole)) = next_line(&mut reader, &mut line) {
        if whole {
            let _ = Request::parse(&String::from_utf8_lossy(&line), &inputs);
        }
    }
});
