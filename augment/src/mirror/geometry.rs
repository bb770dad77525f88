//! The reflection itself: points, directions, planar angles and quaternions across a line (2-D) or a
//! plane (3-D) `normal . x = offset`.

use std::f64::consts::TAU;

use crate::config::AngleWrap;

/// A reflection across `normal . x = offset`.
#[derive(Debug, Clone, PartialEq)]
pub struct Reflection {
    normal: Vec<f64>,
    offset: f64,
    norm2: f64,
}

impl Reflection {
    /// The reflection across `normal . x = offset`; `None` for a zero or non-finite normal.
    pub fn new(normal: &[f64], offset: f64) -> Option<Reflection> {
        let norm2: f64 = normal.iter().map(|n| n * n).sum();
        (norm2 > 0.0 && norm2.is_finite() && offset.is_finite()).then(|| Reflection {
            normal: normal.to_vec(),
            offset,
            norm2,
        })
    }

    /// 2 for a line, 3 for a plane.
    pub fn dim(&self) -> usize {
        self.normal.len()
    }

    /// `x - 2 (n . x - d) / |n|^2 n`.
    pub fn point(&self, x: &[f64]) -> Vec<f64> {
        let k = 2.0 * (dot(&self.normal, x) - self.offset) / self.norm2;
        x.iter().zip(&self.normal).map(|(x, n)| x - k * n).collect()
    }

    /// The linear part only: `v - 2 (n . v) / |n|^2 n`.
    pub fn direction(&self, v: &[f64]) -> Vec<f64> {
        let k = 2.0 * dot(&self.normal, v) / self.norm2;
        v.iter().zip(&self.normal).map(|(v, n)| v - k * n).collect()
    }

    /// The angle of the mirror line (2-D): the direction perpendicular to the normal.
    pub fn line_angle(&self) -> f64 {
        // The direction (-n_y, n_x).
        self.normal[0].atan2(-self.normal[1])
    }

    /// A planar heading: `2 phi - theta - 2 axis`, for a body symmetric about its axis at `axis`.
    pub fn angle(&self, theta: f64, axis: f64) -> f64 {
        2.0 * self.line_angle() - theta - 2.0 * axis
    }

    /// A unit quaternion `(w, v)` (3-D): the rotation `S R S` is `(w, -S v)`.
    pub fn quaternion(&self, w: f64, v: [f64; 3]) -> (f64, [f64; 3]) {
        let s = self.direction(&v);
        (w, [-s[0], -s[1], -s[2]])
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

/// An angle kept in the asked range.
pub fn wrap(theta: f64, range: AngleWrap) -> f64 {
    match range {
        AngleWrap::None => theta,
        AngleWrap::ZeroToTwoPi => theta.rem_euclid(TAU),
        AngleWrap::MinusPiToPi => {
            (theta + std::f64::consts::PI).rem_euclid(TAU) - std::f64::consts::PI
        }
    }
}

/// The difference of two angles, in (-pi, pi].
pub fn angle_difference(a: f64, b: f64) -> f64 {
    wrap(a - b, AngleWrap::MinusPiToPi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

    #[test]
    fn the_push_t_line_maps_the_board_onto_itself() {
        let m = Reflection::new(&[1.0, 1.0], 512.0).expect("line");
        assert_eq!(m.point(&[100.0, 30.0]), vec![482.0, 412.0]);
        assert_eq!(m.direction(&[1.0, 0.0]), vec![0.0, -1.0]);
        // The goal pose (256, 256, pi/4) is kept: theta' = pi/2 - theta for a T symmetric about its y axis.
        let theta = m.angle(FRAC_PI_4, FRAC_PI_2);
        assert!(angle_difference(theta, FRAC_PI_4).abs() < 1e-12, "{theta}");
        assert!(angle_difference(m.angle(0.3, FRAC_PI_2), FRAC_PI_2 - 0.3).abs() < 1e-12);
    }

    #[test]
    fn a_vertical_line_flips_x_and_headings() {
        let m = Reflection::new(&[1.0, 0.0], 0.5).expect("line");
        assert_eq!(m.point(&[0.2, 0.7]), vec![0.8, 0.7]);
        assert!(angle_difference(m.angle(0.3, 0.0), std::f64::consts::PI - 0.3).abs() < 1e-12);
        assert!(Reflection::new(&[0.0, 0.0], 1.0).is_none());
    }

    #[test]
    fn quaternions_across_y_zero_keep_w_and_y() {
        let m = Reflection::new(&[0.0, 1.0, 0.0], 0.0).expect("plane");
        let (w, v) = m.quaternion(0.5, [0.1, 0.2, 0.3]);
        assert_eq!((w, v), (0.5, [-0.1, 0.2, -0.3]));
        let (w2, v2) = m.quaternion(w, v);
        assert_eq!((w2, v2), (0.5, [0.1, 0.2, 0.3]));
    }
}
