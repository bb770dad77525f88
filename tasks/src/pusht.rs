//! Push-T (diffusion_policy's task, gym-pusht's simulator) as dpdata lays it out (`presets/pusht.toml`):
//! `observation.state` holds diffusion_policy's 9 block keypoints (dims 0-17) and the agent (18, 19).

use dpdata_core::planar::{self, Pose};

/// The one bridge to gym-pusht (`tasks/python/pusht.py`): the exact restore of a recorded
/// state, the replay of episodes (`dpdata augment --validate pusht`) and the batch of environments
/// `dpdata eval --env pusht` steps.
pub const BRIDGE: &str = include_str!("../python/pusht.py");

/// The pinned gym-pusht.
#[cfg(feature = "python")]
pub const GYM_PUSHT: dpdata_core::python::Package = dpdata_core::python::Package {
    module: "gym_pusht",
    requirement: "gym-pusht==0.1.8",
};

/// The bridge loaded into `py` (as the module `pusht_bridge`), once gym-pusht is found; an error
/// says how to install it, or what Python raised.
#[cfg(feature = "python")]
pub fn bridge(py: pyo3::Python<'_>) -> Result<pyo3::Bound<'_, pyo3::types::PyModule>, String> {
    dpdata_core::python::ready(py, GYM_PUSHT)?;
    let code = std::ffi::CString::new(BRIDGE).map_err(|e| e.to_string())?;
    pyo3::types::PyModule::from_code(py, &code, c"pusht_bridge.py", c"pusht_bridge")
        .map_err(|e| e.value(py).to_string())
}

/// diffusion_policy's 9 Push-T keypoints in the block frame (pixels): `world = R(theta) local + p`
/// for the block position `p` and angle `theta` of the state (recovered from the demonstrations; the
/// largest spread over all frames is 0.03 px).
pub const KEYPOINTS: [[f64; 2]; 9] = [
    [9.27, 90.04],
    [-60.98, -1.19],
    [60.91, -1.39],
    [-0.27, 25.54],
    [-14.07, 122.82],
    [39.00, 32.86],
    [-39.97, 32.73],
    [-16.82, 62.86],
    [23.54, -1.70],
];

/// Width of the observation: 9 keypoints and the agent.
pub const OBS_DIM: usize = 20;

/// The observation row of a simulator state `[agent_x, agent_y, block_x, block_y, block_angle]`.
pub fn observation(state: &[f64]) -> Vec<f64> {
    let pose = Pose {
        position: [state[2], state[3]],
        angle: state[4],
    };
    let mut row: Vec<f64> = planar::keypoints(&KEYPOINTS, pose)
        .into_iter()
        .flatten()
        .collect();
    row.extend_from_slice(&state[..2]);
    row
}

/// The simulator state `[agent_x, agent_y, block_x, block_y, block_angle]` of an observation row
/// (the block pose fitted from the keypoints) and the fit's largest keypoint residual.
pub fn state(observation: &[f64]) -> (Vec<f64>, f64) {
    let world: Vec<[f64; 2]> = observation[..18]
        .chunks_exact(2)
        .map(|p| [p[0], p[1]])
        .collect();
    let (pose, residual) = planar::fit(&KEYPOINTS, &world);
    (
        vec![
            observation[18],
            observation[19],
            pose.position[0],
            pose.position[1],
            pose.angle,
        ],
        residual,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observations_and_states_invert() {
        let s = [100.0, 200.0, 256.0, 300.0, 1.0];
        let o = observation(&s);
        assert_eq!(o.len(), OBS_DIM);
        // Keypoint 0 (9.27, 90.04) at angle 1 rad.
        let (sin, cos) = 1.0f64.sin_cos();
        assert!((o[0] - (256.0 + cos * 9.27 - sin * 90.04)).abs() < 1e-9);
        let (back, residual) = state(&o);
        assert!(residual < 1e-9);
        assert!(
            back.iter().zip(&s).all(|(a, b)| (a - b).abs() < 1e-9),
            "{back:?}"
        );
    }
}
