//! Push-T (diffusion_policy's task, gym-pusht's simulator) as dpdata lays it out (`presets/pusht.toml`):
//! `observation.state` holds diffusion_policy's 9 block keypoints (dims 0-17) and the agent (18, 19).

use crate::planar::{self, Pose};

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
