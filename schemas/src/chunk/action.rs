//! Action representations (absolute, relative to the current state, delta) and their exact inverses.

use serde::{Deserialize, Serialize};

use crate::config::ActionRepr;

/// Turns absolute action rows into the trained representation and back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionCodec {
    /// The representation.
    pub representation: ActionRepr,
    /// Values per action row.
    pub action_dim: usize,
    /// Action dims taken against the state; the others stay absolute.
    pub action_dims: Vec<usize>,
    /// For each of `action_dims`, the index into the state vector it is taken against.
    pub state_dims: Vec<usize>,
}

impl ActionCodec {
    /// Encodes `rows` absolute action rows (row-major) given the current `state`.
    pub fn encode(&self, actions: &[f64], state: &[f64]) -> Vec<f64> {
        let d = self.action_dim;
        let mut out = actions.to_vec();
        match self.representation {
            ActionRepr::Absolute => {}
            ActionRepr::Relative => {
                for row in out.chunks_exact_mut(d) {
                    for (a, s) in self.action_dims.iter().zip(&self.state_dims) {
                        row[*a] -= state[*s];
                    }
                }
            }
            ActionRepr::Delta => {
                for (k, row) in out.chunks_exact_mut(d).enumerate() {
                    for (a, s) in self.action_dims.iter().zip(&self.state_dims) {
                        let anchor = if k == 0 {
                            state[*s]
                        } else {
                            actions[(k - 1) * d + a]
                        };
                        row[*a] -= anchor;
                    }
                }
            }
        }
        out
    }

    /// The inverse of [`ActionCodec::encode`]: absolute action rows from encoded rows and the state.
    pub fn to_absolute(&self, encoded: &[f64], state: &[f64]) -> Vec<f64> {
        let d = self.action_dim;
        let mut out = encoded.to_vec();
        match self.representation {
            ActionRepr::Absolute => {}
            ActionRepr::Relative => {
                for row in out.chunks_exact_mut(d) {
                    for (a, s) in self.action_dims.iter().zip(&self.state_dims) {
                        row[*a] += state[*s];
                    }
                }
            }
            ActionRepr::Delta => {
                for k in 0..out.len() / d {
                    for (a, s) in self.action_dims.iter().zip(&self.state_dims) {
                        let anchor = if k == 0 {
                            state[*s]
                        } else {
                            out[(k - 1) * d + a]
                        };
                        out[k * d + a] += anchor;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn codec(representation: ActionRepr) -> ActionCodec {
        // Action: [x, y, gripper]; x, y against state dims 2, 3; gripper stays absolute.
        ActionCodec {
            representation,
            action_dim: 3,
            action_dims: vec![0, 1],
            state_dims: vec![2, 3],
        }
    }

    fn values(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = dpdata_core::rng::Rng::new(seed);
        (0..n)
            .map(|_| f64::from(rng.uniform_f32() * 500.0 - 100.0))
            .collect()
    }

    #[test]
    fn every_representation_round_trips_exactly() {
        let actions = values(16 * 3, 1);
        let state = values(5, 2);
        for repr in [
            ActionRepr::Absolute,
            ActionRepr::Relative,
            ActionRepr::Delta,
        ] {
            let c = codec(repr);
            let back = c.to_absolute(&c.encode(&actions, &state), &state);
            let back32: Vec<f32> = back.iter().map(|v| *v as f32).collect();
            let orig32: Vec<f32> = actions.iter().map(|v| *v as f32).collect();
            assert_eq!(back32, orig32, "{repr:?}");
        }
    }

    #[test]
    fn relative_subtracts_the_mapped_state_and_keeps_other_dims() {
        let c = codec(ActionRepr::Relative);
        let encoded = c.encode(&[10.0, 20.0, 0.5], &[0.0, 0.0, 1.0, 2.0]);
        assert_eq!(encoded, vec![9.0, 18.0, 0.5]);
    }

    #[test]
    fn delta_is_row_to_row_after_the_state_anchor() {
        let c = codec(ActionRepr::Delta);
        let encoded = c.encode(&[10.0, 20.0, 0.5, 13.0, 24.0, 1.0], &[0.0, 0.0, 1.0, 2.0]);
        assert_eq!(encoded, vec![9.0, 18.0, 0.5, 3.0, 4.0, 1.0]);
    }
}
