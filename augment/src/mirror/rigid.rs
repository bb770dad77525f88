//! A planar rigid body seen through keypoints: its pose is fitted from them (least squares, rotation
//! and translation), mirrored with the simulator's pivot rule, and the keypoints recomputed from the
//! mirrored pose. A keypoint set that is not itself mirror-symmetric (Push-T's) cannot be permuted.
//!
//! The pose `(p, theta)` is the keypoints' frame: `world = R(theta) local + p`. A simulator that
//! rotates the body about a pivot `c` (pymunk: the centre of gravity) when its pose is set puts the
//! body's origin at `o = p + c - R(theta) c`; that origin is what the reflection keeps, so the mirrored
//! pose is `theta' = 2 phi - theta - 2 axis`, `p' = M(o) - c + R(theta') c`. With `c = 0` the position
//! is mirrored as a point.

use dpdata_core::planar::{self, rotate, Pose};

use super::geometry::Reflection;

/// The compiled rigid-body map of one feature.
#[derive(Debug, Clone, PartialEq)]
pub struct RigidBody {
    /// Dims `x0, y0, x1, y1, ...` of the keypoints.
    pub dims: Vec<usize>,
    /// Keypoints in the body frame.
    pub local: Vec<[f64; 2]>,
    /// The pivot, body frame.
    pub pivot: [f64; 2],
    /// The symmetry axis, body frame (radians).
    pub symmetry_axis: f64,
}

impl RigidBody {
    fn world(&self, row: &[f64]) -> Vec<[f64; 2]> {
        self.dims
            .chunks_exact(2)
            .map(|d| [row[d[0]], row[d[1]]])
            .collect()
    }

    /// The least-squares pose of the keypoints in `row`, and the largest keypoint residual.
    pub fn fit(&self, row: &[f64]) -> (Pose, f64) {
        planar::fit(&self.local, &self.world(row))
    }

    /// The mirrored pose.
    pub fn mirror_pose(&self, pose: Pose, reflection: &Reflection) -> Pose {
        let c = self.pivot;
        let rc = rotate(pose.angle, c);
        let origin = [
            pose.position[0] + c[0] - rc[0],
            pose.position[1] + c[1] - rc[1],
        ];
        let mirrored = reflection.point(&origin);
        let angle = reflection.angle(pose.angle, self.symmetry_axis);
        let rc = rotate(angle, c);
        Pose {
            position: [mirrored[0] - c[0] + rc[0], mirrored[1] - c[1] + rc[1]],
            angle,
        }
    }

    /// Writes the keypoints of `pose` into `out`.
    pub fn write(&self, pose: Pose, out: &mut [f64]) {
        for (d, k) in self
            .dims
            .chunks_exact(2)
            .zip(planar::keypoints(&self.local, pose))
        {
            out[d[0]] = k[0];
            out[d[1]] = k[1];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tee() -> RigidBody {
        RigidBody {
            dims: (0..6).collect(),
            local: vec![[9.27, 90.04], [-60.98, -1.19], [60.91, -1.39]],
            pivot: [0.0, 45.0],
            symmetry_axis: std::f64::consts::FRAC_PI_2,
        }
    }

    #[test]
    fn the_fit_recovers_a_pose_and_the_mirror_is_an_involution() {
        let body = tee();
        let pose = Pose {
            position: [200.0, 310.0],
            angle: 2.5,
        };
        let mut row = vec![0.0; 6];
        body.write(pose, &mut row);
        let (fitted, residual) = body.fit(&row);
        assert!(residual < 1e-9, "{residual}");
        assert!((fitted.position[0] - 200.0).abs() < 1e-9);
        assert!((fitted.angle - 2.5).abs() < 1e-12);
        let m = Reflection::new(&[1.0, 1.0], 512.0).expect("line");
        let once = body.mirror_pose(fitted, &m);
        let twice = body.mirror_pose(once, &m);
        assert!((twice.position[0] - 200.0).abs() < 1e-9);
        assert!((twice.position[1] - 310.0).abs() < 1e-9);
        // Not the point mirror of the position: the pivot moves it.
        let point = m.point(&pose.position);
        let gap =
            ((once.position[0] - point[0]).powi(2) + (once.position[1] - point[1]).powi(2)).sqrt();
        assert!(gap > 1.0, "{gap}");
    }
}
