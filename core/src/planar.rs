//! Planar rigid bodies seen through keypoints: the least-squares pose of a keypoint set whose body-frame
//! coordinates are known, and the keypoints of a pose.

/// A planar pose: `world = R(angle) local + position`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position of the body frame.
    pub position: [f64; 2],
    /// Heading, radians.
    pub angle: f64,
}

/// `v` turned by `angle`.
pub fn rotate(angle: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = angle.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// The keypoints of `pose`, from their body-frame coordinates `local`.
pub fn keypoints(local: &[[f64; 2]], pose: Pose) -> Vec<[f64; 2]> {
    local
        .iter()
        .map(|l| {
            let r = rotate(pose.angle, *l);
            [r[0] + pose.position[0], r[1] + pose.position[1]]
        })
        .collect()
}

/// The pose that puts `local` closest to `world` (least squares over rotation and translation) and
/// the largest distance left between a keypoint and its fitted place.
pub fn fit(local: &[[f64; 2]], world: &[[f64; 2]]) -> (Pose, f64) {
    let n = world.len().max(1) as f64;
    let mean = |points: &[[f64; 2]]| {
        let s = points
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
        [s[0] / n, s[1] / n]
    };
    let (lc, wc) = (mean(local), mean(world));
    let (mut dot, mut cross) = (0.0, 0.0);
    for (l, w) in local.iter().zip(world) {
        let (l, w) = ([l[0] - lc[0], l[1] - lc[1]], [w[0] - wc[0], w[1] - wc[1]]);
        dot += l[0] * w[0] + l[1] * w[1];
        cross += l[0] * w[1] - l[1] * w[0];
    }
    let angle = cross.atan2(dot);
    let r = rotate(angle, lc);
    let pose = Pose {
        position: [wc[0] - r[0], wc[1] - r[1]],
        angle,
    };
    let residual = keypoints(local, pose)
        .iter()
        .zip(world)
        .map(|(k, w)| ((k[0] - w[0]).powi(2) + (k[1] - w[1]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    (pose, residual)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_recovers_the_pose_of_exact_keypoints() {
        let local = [[9.27, 90.04], [-60.98, -1.19], [60.91, -1.39]];
        let pose = Pose {
            position: [200.0, 310.0],
            angle: 2.5,
        };
        let (fitted, residual) = fit(&local, &keypoints(&local, pose));
        assert!(residual < 1e-9, "{residual}");
        assert!(
            (fitted.position[0] - 200.0).abs() < 1e-9 && (fitted.position[1] - 310.0).abs() < 1e-9
        );
        assert!((fitted.angle - 2.5).abs() < 1e-12);
    }
}
