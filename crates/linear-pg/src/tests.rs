//! Tests of the estimator and the loop on a scalar drift system.

use rl_core::{Env, EnvSpec, RlError, Step};

use crate::train::chunk_gradient;
use crate::{LinearPgError, LinearPgParams, LinearPolicy, train};

/// `x_{t+1} = x_t + a_t` from an unknown `x_0 in [-1, 1)` picked by the seed, observed;
/// reward `-x_T^2` at the end. `bad_reward` makes the last reward NaN; `overrun` makes
/// the episode run past the spec's horizon.
struct Drift {
    spec: EnvSpec,
    x: f64,
    t: usize,
    bad_reward: bool,
    overrun: bool,
}

impl Env for Drift {
    type Info = ();
    type Error = RlError;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, RlError> {
        self.x = (seed % 1000) as f64 / 500.0 - 1.0;
        self.t = 0;
        Ok(vec![self.x as f32])
    }
    fn step(&mut self, a: &[f64]) -> Result<Step, RlError> {
        self.x += a[0];
        self.t += 1;
        let done = self.t == self.spec.horizon + usize::from(self.overrun);
        let reward = match (done, self.bad_reward) {
            (true, true) => f64::NAN,
            (true, false) => -self.x * self.x,
            _ => 0.0,
        };
        Ok(Step {
            observation: vec![self.x as f32],
            reward,
            terminated: done,
            truncated: false,
            info: (),
        })
    }
}

fn drift(bad_reward: bool, overrun: bool) -> Drift {
    Drift {
        spec: EnvSpec {
            obs_dim: 1,
            act_dim: 1,
            action_low: vec![-2.0],
            action_high: vec![2.0],
            horizon: 2,
        },
        x: 0.0,
        t: 0,
        bad_reward,
        overrun,
    }
}

fn make() -> Result<Drift, RlError> {
    Ok(drift(false, false))
}

#[test]
fn the_estimate_agrees_with_the_exact_gradient() {
    // At W = 0, R = -(x_0 + a_0 + a_1)^2 has dR/da_t = -2 x_0 and phi_0 = (1, x_0),
    // phi_1 = (1, x_0, x_1 = x_0): dR/dW_0 = -2 x_0 (1, x_0), dR/dW_1 = -2 x_0 (1, x_0, x_0)
    // (differentiated by hand). The same pairs give the exact mean.
    let p = LinearPgParams {
        pairs: 20_000,
        ..Default::default()
    };
    let policy = LinearPolicy::zeros(&drift(false, false).spec, None).unwrap();
    let mut env = drift(false, false);
    let g = chunk_gradient(&mut env, &policy, &p, 0, 0..p.pairs, 0.0)
        .unwrap()
        .gradient;
    let mut exact = [0.0; 5];
    for i in 0..p.pairs {
        let x = env.reset(rl_core::trajectory_seed(p.seed, i)).unwrap()[0] as f64;
        let d = -2.0 * x;
        for (e, v) in exact.iter_mut().zip([d, d * x, d, d * x, d * x]) {
            *e += v;
        }
    }
    for (k, (g, e)) in g.iter().zip(exact).enumerate() {
        let (g, e) = (g / p.pairs as f64, e / p.pairs as f64);
        // Monte Carlo error of the xi average, about sqrt(2 / P) |dR/dW| ~ 0.01.
        assert!((g - e).abs() < 0.05, "weight {k}: estimate {g}, exact {e}");
    }
}

#[test]
fn the_fresh_draw_estimate_agrees_with_the_exact_gradient() {
    // Without common draws the two episodes of a pair see different x_0; the likelihood-
    // ratio estimate is unbiased for any sigma (no clipping here), so a wide sigma keeps
    // its variance small. The exact mean is over both streams of x_0, as above.
    let p = LinearPgParams {
        pairs: 20_000,
        sigma: 0.3,
        common_draws: false,
        ..Default::default()
    };
    let policy = LinearPolicy::zeros(&drift(false, false).spec, None).unwrap();
    let mut env = drift(false, false);
    let g = chunk_gradient(&mut env, &policy, &p, 0, 0..p.pairs, -1.0 / 3.0)
        .unwrap()
        .gradient;
    let mut exact = [0.0; 5];
    for i in 0..p.pairs {
        for seed in [
            rl_core::trajectory_seed(p.seed, i),
            rl_core::trajectory_seed(p.seed ^ crate::train::ANTITHETIC_SEED, i),
        ] {
            let x = env.reset(seed).unwrap()[0] as f64;
            let d = -2.0 * x;
            // Under the noise, x_1 = x_0 + sigma xi_0 adds E[-2 sigma xi_0 * sigma xi_0] =
            // -2 sigma^2 to the gradient on the weight of x_1.
            let noise = -2.0 * p.sigma * p.sigma;
            for (e, v) in exact.iter_mut().zip([d, d * x, d, d * x, d * x + noise]) {
                *e += 0.5 * v;
            }
        }
    }
    for (k, (g, e)) in g.iter().zip(exact).enumerate() {
        let (g, e) = (g / p.pairs as f64, e / p.pairs as f64);
        assert!((g - e).abs() < 0.05, "weight {k}: estimate {g}, exact {e}");
    }
}

#[test]
fn learns_the_feedback_and_numbers_do_not_depend_on_threads() {
    let params = LinearPgParams {
        iterations: 200,
        pairs: 20,
        learning_rate: 0.05,
        validate_every: 50,
        ..Default::default()
    };
    let config = params.check().unwrap();
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| train(make, &config, |_| {}).unwrap())
    };
    let one = run(1);
    assert_eq!(one, run(3));
    assert_eq!(one.trajectories, 200 * 2 * 20);
    assert_eq!(one.curve.len(), 5);
    let (first, last) = (&one.curve[0], one.curve.last().unwrap());
    // Doing nothing leaves E[x_0^2] = 1/3; the feedback a_0 = -x_0 gets to 0.
    assert!((first.mean_return + 1.0 / 3.0).abs() < 0.05, "{first:?}");
    assert!(last.mean_return > -0.01, "{last:?}");
    // The two steps share the correction: a_0 + a_1 = -x_0 whatever x_0, so the
    // summed reaction to x_0 is -1 (a_1 reads x_1 = x_0 + a_0 too).
    let policy = &one.policy;
    for x in [-0.8_f32, 0.3] {
        let a0 = policy.action(0, &[x]).unwrap()[0];
        let a1 = policy.action(1, &[x, x + a0 as f32]).unwrap()[0];
        assert!(
            (f64::from(x) + a0 + a1).abs() < 0.1,
            "x_0 = {x}: {a0} + {a1}"
        );
    }
}

#[test]
fn fresh_draws_learn_too() {
    let params = LinearPgParams {
        iterations: 300,
        pairs: 20,
        learning_rate: 0.05,
        common_draws: false,
        memory: Some(1),
        validate_every: 300,
        ..Default::default()
    };
    let trained = train(make, &params.check().unwrap(), |_| {}).unwrap();
    let last = trained.curve.last().unwrap();
    assert!(last.mean_return > -0.05, "{last:?}");
}

#[test]
fn bad_settings_and_environments_are_named() {
    for (field, p) in [
        (
            "iterations",
            LinearPgParams {
                iterations: 0,
                ..Default::default()
            },
        ),
        (
            "pairs",
            LinearPgParams {
                pairs: 0,
                ..Default::default()
            },
        ),
        (
            "sigma",
            LinearPgParams {
                sigma: 0.0,
                ..Default::default()
            },
        ),
        (
            "learning_rate",
            LinearPgParams {
                learning_rate: f64::NAN,
                ..Default::default()
            },
        ),
        (
            "validation",
            LinearPgParams {
                validation: 0,
                ..Default::default()
            },
        ),
    ] {
        let e = p.check().unwrap_err();
        assert!(e.to_string().contains(field), "{field}: {e}");
    }
    let config = LinearPgParams {
        iterations: 1,
        pairs: 2,
        ..Default::default()
    }
    .check()
    .unwrap();
    let nan = train(|| Ok::<_, RlError>(drift(true, false)), &config, |_| {});
    assert!(
        matches!(nan, Err(LinearPgError::NonFinite { .. })),
        "{nan:?}"
    );
    let long = train(|| Ok::<_, RlError>(drift(false, true)), &config, |_| {});
    // The first validation meets it, through the policy seam.
    let e = long.unwrap_err().to_string();
    assert!(e.contains("horizon"), "{e}");
}
