//! The DDPM noise schedule (`squaredcos_cap_v2`, 100 training steps, epsilon prediction) with the
//! DDPM (`fixed_small` variance) and DDIM (eta 0, "leading" spacing, final alpha 1) update rules,
//! both clipping the predicted clean sample to [-1, 1], as diffusers 0.11.1 in diffusion_policy.

/// The cumulative products of a cosine beta schedule.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    /// `beta_t`.
    pub betas: Vec<f64>,
    /// `alpha_bar_t = prod_{s <= t} (1 - beta_s)`.
    pub alphas_cumprod: Vec<f64>,
}

/// How sampling steps through the schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sampler {
    /// Ancestral DDPM, one step per training step (stochastic).
    Ddpm,
    /// Deterministic DDIM with `steps` evenly spaced ("leading") timesteps.
    Ddim {
        /// Number of inference steps.
        steps: usize,
    },
}

impl NoiseSchedule {
    /// `squaredcos_cap_v2` with `steps` training steps: `alpha_bar(s) = cos²((s + 0.008) / 1.008 · π/2)`,
    /// `beta_i = min(1 - alpha_bar((i+1)/T) / alpha_bar(i/T), 0.999)`.
    pub fn squaredcos_cap_v2(steps: usize) -> NoiseSchedule {
        let alpha_bar = |s: f64| {
            ((s + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        let betas: Vec<f64> = (0..steps)
            .map(|i| {
                let (t1, t2) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
                (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999)
            })
            .collect();
        let mut product = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                product *= 1.0 - b;
                product
            })
            .collect();
        NoiseSchedule {
            betas,
            alphas_cumprod,
        }
    }

    /// Number of training steps.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// Whether the schedule has no steps.
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// `x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) eps`, in place over one sample's values.
    pub fn add_noise(&self, x0: &mut [f32], noise: &[f32], t: usize) {
        let ab = self.alphas_cumprod[t];
        let (a, b) = (ab.sqrt(), (1.0 - ab).sqrt());
        for (x, e) in x0.iter_mut().zip(noise) {
            *x = (a * f64::from(*x) + b * f64::from(*e)) as f32;
        }
    }

    /// The timesteps a sampler visits, first to last.
    pub fn timesteps(&self, sampler: Sampler) -> Vec<usize> {
        let n = self.len();
        match sampler {
            Sampler::Ddpm => (0..n).rev().collect(),
            Sampler::Ddim { steps } => {
                let steps = steps.clamp(1, n);
                let ratio = n / steps;
                (0..steps).rev().map(|i| i * ratio).collect()
            }
        }
    }

    /// The predicted clean sample, clipped to [-1, 1].
    fn clean(&self, x: f64, eps: f64, t: usize) -> f64 {
        let ab = self.alphas_cumprod[t];
        ((x - (1.0 - ab).sqrt() * eps) / ab.sqrt()).clamp(-1.0, 1.0)
    }

    /// One DDPM step from `t` to `t - 1` over a sample's values; `noise` is a standard normal draw
    /// (unused at t = 0).
    pub fn ddpm_step(&self, x: &mut [f32], eps: &[f32], t: usize, noise: &[f32]) {
        let ab = self.alphas_cumprod[t];
        let ab_prev = if t > 0 {
            self.alphas_cumprod[t - 1]
        } else {
            1.0
        };
        let beta = 1.0 - ab / ab_prev;
        let c0 = ab_prev.sqrt() * beta / (1.0 - ab);
        let ct = (1.0 - beta).sqrt() * (1.0 - ab_prev) / (1.0 - ab);
        let sigma = if t > 0 {
            ((1.0 - ab_prev) / (1.0 - ab) * beta).max(1e-20).sqrt()
        } else {
            0.0
        };
        for ((x, e), z) in x.iter_mut().zip(eps).zip(noise) {
            let xv = f64::from(*x);
            let x0 = self.clean(xv, f64::from(*e), t);
            *x = (c0 * x0 + ct * xv + sigma * f64::from(*z)) as f32;
        }
    }

    /// One deterministic DDIM step from `t` to `prev` (`None` past the last step: alpha_bar = 1).
    pub fn ddim_step(&self, x: &mut [f32], eps: &[f32], t: usize, prev: Option<usize>) {
        let ab_prev = prev.map_or(1.0, |p| self.alphas_cumprod[p]);
        for (x, e) in x.iter_mut().zip(eps) {
            let (xv, ev) = (f64::from(*x), f64::from(*e));
            // diffusers keeps the model's own noise for the direction (use_clipped_model_output off).
            let x0 = self.clean(xv, ev, t);
            *x = (ab_prev.sqrt() * x0 + (1.0 - ab_prev).sqrt() * ev) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_schedule_matches_diffusers_values() {
        let s = NoiseSchedule::squaredcos_cap_v2(100);
        let close = |a: f64, b: f64, rel: f64| (a - b).abs() <= rel * b.abs();
        assert!(close(s.betas[0], 6.313e-4, 1e-3), "{}", s.betas[0]);
        assert!(close(s.betas[1], 1.117e-3, 1e-3), "{}", s.betas[1]);
        assert!(close(s.betas[49], 0.03059, 1e-3), "{}", s.betas[49]);
        assert!(close(s.betas[98], 0.7499, 1e-3), "{}", s.betas[98]);
        assert_eq!(s.betas[99], 0.999);
        assert!(close(s.alphas_cumprod[0], 0.99937, 1e-4));
        assert!(close(s.alphas_cumprod[49], 0.49384, 1e-3));
        assert!(
            close(s.alphas_cumprod[99], 2.43e-7, 1e-2),
            "{}",
            s.alphas_cumprod[99]
        );
    }

    #[test]
    fn ddim_uses_leading_spacing() {
        let s = NoiseSchedule::squaredcos_cap_v2(100);
        let t = s.timesteps(Sampler::Ddim { steps: 16 });
        assert_eq!(t.len(), 16);
        assert_eq!((t[0], t[1], t[14], t[15]), (90, 84, 6, 0));
        assert_eq!(s.timesteps(Sampler::Ddim { steps: 10 })[0], 90);
        assert_eq!(s.timesteps(Sampler::Ddpm).len(), 100);
    }

    #[test]
    fn a_perfect_noise_prediction_recovers_the_clean_sample() {
        let s = NoiseSchedule::squaredcos_cap_v2(100);
        let x0 = [0.3f32, -0.7, 0.9];
        let eps = [0.5f32, 1.2, -0.4];
        for sampler in [Sampler::Ddim { steps: 10 }, Sampler::Ddpm] {
            let mut x = x0;
            s.add_noise(&mut x, &eps, 90);
            let steps = s.timesteps(sampler);
            // Feed back the exact noise that would map x to x0 at every step.
            for (i, t) in steps.iter().enumerate() {
                let ab = s.alphas_cumprod[*t];
                let e: Vec<f32> = x
                    .iter()
                    .zip(x0)
                    .map(|(x, c)| {
                        ((f64::from(*x) - ab.sqrt() * f64::from(c)) / (1.0 - ab).sqrt()) as f32
                    })
                    .collect();
                match sampler {
                    Sampler::Ddim { .. } => s.ddim_step(&mut x, &e, *t, steps.get(i + 1).copied()),
                    Sampler::Ddpm => s.ddpm_step(&mut x, &e, *t, &[0.0; 3]),
                }
            }
            for (a, b) in x.iter().zip(x0) {
                assert!((a - b).abs() < 1e-4, "{sampler:?}: {a} vs {b}");
            }
        }
    }
}
