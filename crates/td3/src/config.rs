//! Hyperparameters: the unchecked [`Td3Params`] builder, the validated [`Td3Config`], and
//! [`ActionBounds`].

use serde::{Deserialize, Serialize};

use crate::error::{Result, Td3Error};

/// Which history encoder summarises the history window.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, Default)]
pub enum EncoderKind {
    /// A single-layer LSTM read at the last valid step (LSTM-TD3's memory). Default.
    #[default]
    Lstm,
    /// One `Linear + ReLU` over the whole zero-padded window, most recent pair last: cheaper,
    /// no recurrence, but it cannot generalise across window positions as an LSTM does.
    Mlp,
}

/// How [`crate::Agent::update`] forms its mini-batch and runs the memory branch.
///
/// Serialised in lower case (`"windows"`, `"episodes"`); a configuration without the field
/// means [`Batching::Windows`].
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Batching {
    /// `batch_size` transitions sampled uniformly, each with its own history windows `h_t`
    /// and `h_{t+1}`, each window encoded from scratch (LSTM-TD3). Default.
    #[default]
    Windows,
    /// Whole stored episodes sampled uniformly, `round(batch_size * episodes / transitions)`
    /// of them (`round(batch_size / T)` for episodes of fixed length `T`), and every step of
    /// them trained on; one LSTM pass per episode yields the histories of all its steps.
    /// Exact (the same encodings as [`Batching::Windows`]) because every episode is at
    /// most `history_len` long: an update that samples a longer one fails with
    /// [`crate::Td3Error::EpisodeTooLong`] (check up front with
    /// [`Td3Config::check_episode_len`]). Needs the LSTM encoder and `history_len > 0`.
    Episodes,
}

/// Unchecked hyperparameters. Build one (field by field or from JSON/TOML via serde; missing
/// fields take their defaults, unknown fields are rejected), then call [`Td3Params::check`].
///
/// Defaults follow LSTM-TD3 for the network layout and the paper (arXiv 2206.14420) for the
/// learning rates (1e-5), batch size (100) and history length (20).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Td3Params {
    /// `l`: number of past (observation, action) pairs fed to the memory branch; 0 is plain TD3.
    pub history_len: usize,
    /// Units of the history encoder (LSTM hidden size, or MLP encoder width).
    pub hidden: usize,
    /// Widths of the `Linear + ReLU` layers applied to each pair before the encoder.
    pub mem_pre_layers: Vec<usize>,
    /// Widths of the `Linear + ReLU` layers after the encoder.
    pub mem_after_layers: Vec<usize>,
    /// Widths of the current-feature branch (`o_t` for the actor, `(o_t, a_t)` for critics).
    pub cur_layers: Vec<usize>,
    /// Widths of the combination `Linear + ReLU` layers before the output layer.
    pub comb_layers: Vec<usize>,
    /// History encoder.
    pub encoder: EncoderKind,
    /// How updates batch the memory branch: per-transition windows (default) or whole
    /// episodes with one recurrent pass each (see [`Batching`]).
    pub batching: Batching,
    /// Discount factor `gamma` in `[0, 1]`.
    pub gamma: f64,
    /// `n` of the `n`-step TD target: `y_t = sum_{j<m} gamma^j r_{t+j} + gamma^m (1 - d)
    /// min_i Q'_i(o_{t+m}, a'_{t+m}, h_{t+m})` with `m = min(n, steps left in the stored
    /// episode)`. 1 (the default) is TD3's one-step backup. `n > 1` needs
    /// [`Batching::Episodes`], where each sampled episode holds the later steps; the target
    /// is not corrected for the replayed actions being off-policy (as in Rainbow and
    /// D4PG), so it suits small exploration noise or a small buffer.
    pub n_step: usize,
    /// Polyak coefficient `rho` in `[0, 1)`: `target <- rho target + (1 - rho) online`.
    pub polyak: f64,
    /// Adam learning rate of the actor.
    pub actor_lr: f64,
    /// Adam learning rate of the twin critics.
    pub critic_lr: f64,
    /// Adam `beta1`.
    pub adam_beta1: f64,
    /// Adam `beta2`.
    pub adam_beta2: f64,
    /// Adam `epsilon`.
    pub adam_eps: f64,
    /// Decoupled weight decay of the actor's optimiser (AdamW: `w <- w - lr * wd * w` each
    /// step); 0 is plain Adam, the default. Shrinks weights the critic gives no consistent
    /// signal for, such as those on observation channels that are pure noise.
    pub actor_weight_decay: f64,
    /// Decoupled weight decay of the critics' optimiser; 0 (plain Adam) by default.
    pub critic_weight_decay: f64,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Capacity of the agent's replay buffer in transitions (FIFO eviction).
    pub buffer_capacity: usize,
    /// Standard deviation of the Gaussian exploration noise, in action units (absolute).
    pub act_noise: f64,
    /// Standard deviation of the target-policy smoothing noise, in action units (absolute).
    pub target_noise: f64,
    /// Clip of the smoothing noise, in action units (absolute).
    pub noise_clip: f64,
    /// The actor and targets are updated every `policy_delay` critic updates.
    pub policy_delay: usize,
    /// Coefficient `c` of an action-magnitude penalty added to the actor's loss:
    /// `-Q1(o, mu(o)) + c * mean(u^2)` with `u = (a - mid) / half_width` the action
    /// rescaled to `[-1, 1]` (DDPG+HER's `action_l2`). 0, the default, is plain TD3. A small
    /// `c` breaks ties between actions the critic values alike in favour of the centre of the
    /// box, and keeps the actor's `tanh` away from saturation at the bounds.
    pub action_penalty: f64,
    /// Dead zone `tau` of the action penalty, in `[0, 1)`: the penalty becomes
    /// `c * mean(max(|u| - tau, 0)^2)`, so actions within `tau` of the centre (in units of the
    /// half-width) cost nothing and only those near the bounds are pushed back. 0, the
    /// default, is the plain `c * mean(u^2)`. A dead zone keeps the actor off the saturated
    /// `tanh` without biasing the policy towards the centre where the optimum lies inside.
    pub action_penalty_deadzone: f64,
    /// Initial weights and bias of the actor's output layer from `U(-x, x)` when `x > 0`
    /// (DDPG's final-layer initialisation, `x = 3e-3`), so that the initial policy acts at
    /// the centre of the box; 0 (the default) keeps PyTorch's `U(-1/sqrt(fan_in), ..)`.
    pub actor_out_init: f64,
    /// Threads of one update: 2 (the default) runs the twin critics' forward and backward
    /// passes side by side on two threads, 1 runs them one after the other. The numbers are
    /// the same bit for bit either way; it is a matter of speed on a machine with two cores
    /// or more.
    pub threads: usize,
    /// Seed of the agent's random number generator (weights, noise, sampling).
    pub seed: u64,
}

impl Default for Td3Params {
    fn default() -> Self {
        Self {
            history_len: 20,
            hidden: 128,
            mem_pre_layers: vec![128],
            mem_after_layers: vec![],
            cur_layers: vec![128, 128],
            comb_layers: vec![128],
            encoder: EncoderKind::Lstm,
            batching: Batching::Windows,
            gamma: 0.99,
            n_step: 1,
            polyak: 0.995,
            actor_lr: 1e-5,
            critic_lr: 1e-5,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            actor_weight_decay: 0.0,
            critic_weight_decay: 0.0,
            batch_size: 100,
            buffer_capacity: 1_000_000,
            act_noise: 0.1,
            target_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            action_penalty: 0.0,
            action_penalty_deadzone: 0.0,
            actor_out_init: 0.0,
            threads: 2,
            seed: 0,
        }
    }
}

fn invalid(field: &'static str, value: impl std::fmt::Debug, expected: &'static str) -> Td3Error {
    Td3Error::InvalidParameter {
        field,
        value: format!("{value:?}"),
        expected,
    }
}

/// Upper limit on widths, history length and batch size: far above any sensible value, low
/// enough that tensor sizes cannot overflow.
pub(crate) const MAX_SIZE: usize = 1 << 16;

fn positive(field: &'static str, v: usize) -> Result<()> {
    if v == 0 {
        return Err(invalid(field, v, "> 0"));
    }
    Ok(())
}

fn bounded(field: &'static str, v: usize) -> Result<()> {
    if v > MAX_SIZE {
        return Err(invalid(field, v, "<= 65536"));
    }
    Ok(())
}

fn layers(field: &'static str, v: &[usize]) -> Result<()> {
    if v.iter().any(|&w| w == 0 || w > MAX_SIZE) || v.len() > 64 {
        return Err(invalid(field, v, "at most 64 widths, each in 1..=65536"));
    }
    Ok(())
}

fn unit_interval(field: &'static str, v: f64, closed: bool) -> Result<()> {
    let ok = v.is_finite() && v >= 0.0 && (v < 1.0 || (closed && v == 1.0));
    if !ok {
        let expected = if closed { "in [0, 1]" } else { "in [0, 1)" };
        return Err(invalid(field, v, expected));
    }
    Ok(())
}

/// An Adam step size: finite, `> 0` and at most 1 (a larger step throws the weights far
/// outside any trained range in one update, and 1e300 overflows them to infinity).
pub(crate) fn learning_rate(field: &'static str, v: f64) -> Result<()> {
    if !(v.is_finite() && v > 0.0 && v <= 1.0) {
        return Err(invalid(field, v, "in (0, 1]"));
    }
    Ok(())
}

pub(crate) fn positive_finite(field: &'static str, v: f64) -> Result<()> {
    if !(v.is_finite() && v > 0.0) {
        return Err(invalid(field, v, "finite and > 0"));
    }
    Ok(())
}

fn non_negative(field: &'static str, v: f64) -> Result<()> {
    if !(v.is_finite() && v >= 0.0) {
        return Err(invalid(field, v, "finite and >= 0"));
    }
    Ok(())
}

impl Td3Params {
    /// Validates every field and returns the checked configuration, or a
    /// [`Td3Error::InvalidParameter`] naming the first offending field.
    pub fn check(&self) -> Result<Td3Config> {
        bounded("history_len", self.history_len)?;
        positive("hidden", self.hidden)?;
        bounded("hidden", self.hidden)?;
        layers("mem_pre_layers", &self.mem_pre_layers)?;
        layers("mem_after_layers", &self.mem_after_layers)?;
        layers("cur_layers", &self.cur_layers)?;
        layers("comb_layers", &self.comb_layers)?;
        unit_interval("gamma", self.gamma, true)?;
        unit_interval("polyak", self.polyak, false)?;
        learning_rate("actor_lr", self.actor_lr)?;
        learning_rate("critic_lr", self.critic_lr)?;
        unit_interval("adam_beta1", self.adam_beta1, false)?;
        unit_interval("adam_beta2", self.adam_beta2, false)?;
        positive_finite("adam_eps", self.adam_eps)?;
        non_negative("actor_weight_decay", self.actor_weight_decay)?;
        non_negative("critic_weight_decay", self.critic_weight_decay)?;
        positive("batch_size", self.batch_size)?;
        bounded("batch_size", self.batch_size)?;
        positive("buffer_capacity", self.buffer_capacity)?;
        non_negative("act_noise", self.act_noise)?;
        non_negative("target_noise", self.target_noise)?;
        non_negative("noise_clip", self.noise_clip)?;
        positive("policy_delay", self.policy_delay)?;
        non_negative("action_penalty", self.action_penalty)?;
        unit_interval(
            "action_penalty_deadzone",
            self.action_penalty_deadzone,
            false,
        )?;
        non_negative("actor_out_init", self.actor_out_init)?;
        if !(1..=2).contains(&self.threads) {
            return Err(invalid("threads", self.threads, "1 or 2"));
        }
        positive("n_step", self.n_step)?;
        bounded("n_step", self.n_step)?;
        if self.n_step > 1 && self.batching != Batching::Episodes {
            return Err(invalid(
                "n_step",
                self.n_step,
                "1 unless batching = episodes (n-step targets read the later steps of each sampled episode)",
            ));
        }
        if self.batching == Batching::Episodes && self.history_len == 0 {
            // Named by the setting that was most likely changed: a memoryless agent.
            return Err(invalid(
                "history_len",
                self.history_len,
                "> 0 with batching = episodes (episode batching runs the LSTM over whole episodes); a memoryless agent needs batching = windows",
            ));
        }
        if self.batching == Batching::Episodes && self.encoder != EncoderKind::Lstm {
            return Err(invalid(
                "encoder",
                self.encoder,
                "Lstm with batching = episodes (episode batching runs the LSTM over whole episodes); another encoder needs batching = windows",
            ));
        }
        Ok(Td3Config {
            params: self.clone(),
        })
    }
}

/// Validated hyperparameters; obtain one from [`Td3Params::check`].
#[derive(Clone, Debug, PartialEq)]
pub struct Td3Config {
    params: Td3Params,
}

impl Td3Config {
    /// The parameters this configuration was checked from.
    pub fn params(&self) -> &Td3Params {
        &self.params
    }
    /// History length `l` (0: plain TD3, no memory branch).
    pub fn history_len(&self) -> usize {
        self.params.history_len
    }
    /// Mini-batch size.
    pub fn batch_size(&self) -> usize {
        self.params.batch_size
    }
    /// Replay capacity in transitions.
    pub fn buffer_capacity(&self) -> usize {
        self.params.buffer_capacity
    }
    /// Seed of the agent's RNG.
    pub fn seed(&self) -> u64 {
        self.params.seed
    }
    /// How updates batch the memory branch.
    pub fn batching(&self) -> Batching {
        self.params.batching
    }
    /// Checks that episodes of up to `max_episode_len` transitions can be trained on: always
    /// true for [`Batching::Windows`]; for [`Batching::Episodes`] it needs
    /// `max_episode_len <= history_len`, else [`Td3Error::EpisodeTooLong`]. A runner that
    /// knows its environment's horizon calls this before training, instead of meeting the
    /// error at the first update that samples a long episode.
    pub fn check_episode_len(&self, max_episode_len: usize) -> Result<()> {
        if self.params.batching == Batching::Episodes && max_episode_len > self.params.history_len {
            return Err(Td3Error::EpisodeTooLong {
                len: max_episode_len,
                history_len: self.params.history_len,
            });
        }
        Ok(())
    }
}

/// Per-dimension action bounds `low[i] < high[i]`, both finite. The actor's `tanh` output is
/// mapped affinely onto `[low, high]`, so asymmetric bounds are fine.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionBounds {
    /// Lower bound per action dimension.
    pub low: Vec<f32>,
    /// Upper bound per action dimension.
    pub high: Vec<f32>,
}

impl ActionBounds {
    /// Checked constructor.
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Result<Self> {
        let b = Self { low, high };
        b.check()?;
        Ok(b)
    }
    /// The same bounds `[low, high]` on each of `dim` dimensions.
    pub fn uniform(dim: usize, low: f32, high: f32) -> Result<Self> {
        Self::new(vec![low; dim], vec![high; dim])
    }
    /// Number of action dimensions.
    pub fn dim(&self) -> usize {
        self.low.len()
    }
    /// Checks `low.len() == high.len() > 0`, finiteness and `low < high`.
    pub fn check(&self) -> Result<()> {
        let bad = |reason: String| Err(Td3Error::InvalidBounds { reason });
        if self.low.len() != self.high.len() {
            return bad(format!(
                "{} lower but {} upper bounds",
                self.low.len(),
                self.high.len()
            ));
        }
        if self.low.is_empty() {
            return bad("no action dimensions".into());
        }
        for (i, (l, h)) in self.low.iter().zip(&self.high).enumerate() {
            if !(l.is_finite() && h.is_finite() && l < h) {
                return bad(format!(
                    "dimension {i}: need finite low < high, got [{l}, {h}]"
                ));
            }
        }
        Ok(())
    }
    /// Clamps `a` into the bounds in place.
    pub fn clamp(&self, a: &mut [f32]) {
        for ((x, l), h) in a.iter_mut().zip(&self.low).zip(&self.high) {
            *x = x.clamp(*l, *h);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(p: &Td3Params) -> &'static str {
        match p.check() {
            Err(Td3Error::InvalidParameter { field, .. }) => field,
            other => panic!("expected an invalid parameter, got {other:?}"),
        }
    }

    #[test]
    fn defaults_check_and_roundtrip_json() {
        let p = Td3Params::default();
        let c = p.check().unwrap();
        assert_eq!(c.params(), &p);
        let json = serde_json::to_string(&p).unwrap();
        let back: Td3Params = serde_json::from_str(&json).unwrap();
        assert_eq!(back, p);
        let partial: Td3Params = serde_json::from_str(r#"{"gamma":0.9}"#).unwrap();
        assert_eq!(partial.gamma, 0.9);
        assert_eq!(partial.hidden, 128);
        assert!(serde_json::from_str::<Td3Params>(r#"{"gama":0.9}"#).is_err());
    }

    #[test]
    fn each_violation_names_its_field() {
        let d = Td3Params::default;
        assert_eq!(field_of(&Td3Params { gamma: 1.5, ..d() }), "gamma");
        assert_eq!(
            field_of(&Td3Params {
                gamma: f64::NAN,
                ..d()
            }),
            "gamma"
        );
        assert_eq!(field_of(&Td3Params { polyak: 1.0, ..d() }), "polyak");
        assert_eq!(
            field_of(&Td3Params {
                actor_lr: 0.0,
                ..d()
            }),
            "actor_lr"
        );
        assert_eq!(
            field_of(&Td3Params {
                critic_lr: f64::INFINITY,
                ..d()
            }),
            "critic_lr"
        );
        // Finite but meaningless: refused before any update overflows the weights.
        for lr in [1.5, 1e300] {
            assert_eq!(
                field_of(&Td3Params {
                    actor_lr: lr,
                    ..d()
                }),
                "actor_lr"
            );
        }
        assert_eq!(field_of(&Td3Params { hidden: 0, ..d() }), "hidden");
        assert_eq!(
            field_of(&Td3Params {
                hidden: 1 << 20,
                ..d()
            }),
            "hidden"
        );
        assert_eq!(
            field_of(&Td3Params {
                history_len: 1 << 20,
                ..d()
            }),
            "history_len"
        );
        assert_eq!(
            field_of(&Td3Params {
                batch_size: 0,
                ..d()
            }),
            "batch_size"
        );
        assert_eq!(
            field_of(&Td3Params {
                buffer_capacity: 0,
                ..d()
            }),
            "buffer_capacity"
        );
        assert_eq!(
            field_of(&Td3Params {
                act_noise: -0.1,
                ..d()
            }),
            "act_noise"
        );
        assert_eq!(
            field_of(&Td3Params {
                target_noise: -1.0,
                ..d()
            }),
            "target_noise"
        );
        assert_eq!(
            field_of(&Td3Params {
                noise_clip: f64::NAN,
                ..d()
            }),
            "noise_clip"
        );
        assert_eq!(
            field_of(&Td3Params {
                policy_delay: 0,
                ..d()
            }),
            "policy_delay"
        );
        assert_eq!(
            field_of(&Td3Params {
                cur_layers: vec![4, 0],
                ..d()
            }),
            "cur_layers"
        );
        assert_eq!(
            field_of(&Td3Params {
                adam_beta2: 1.0,
                ..d()
            }),
            "adam_beta2"
        );
        // Boundary values that are valid.
        assert!(
            Td3Params {
                gamma: 1.0,
                polyak: 0.0,
                history_len: 0,
                ..d()
            }
            .check()
            .is_ok()
        );
    }

    #[test]
    fn batching_parses_defaults_and_is_checked() {
        // Configurations and checkpoints from before the option mean windows.
        let old: Td3Params = serde_json::from_str(r#"{"history_len":20}"#).unwrap();
        assert_eq!(old.batching, Batching::Windows);
        assert_eq!(old, Td3Params::default());
        for (text, want) in [
            (r#"{"batching":"episodes"}"#, Batching::Episodes),
            (r#"{"batching":"windows"}"#, Batching::Windows),
        ] {
            let p: Td3Params = serde_json::from_str(text).unwrap();
            assert_eq!(p.batching, want, "{text}");
            assert_eq!(p.check().unwrap().batching(), want);
        }
        let err = serde_json::from_str::<Td3Params>(r#"{"batching":"episode"}"#)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("unknown variant `episode`, expected `windows` or `episodes`"),
            "{err}"
        );
        let json = serde_json::to_string(&Td3Params {
            batching: Batching::Episodes,
            ..Td3Params::default()
        })
        .unwrap();
        assert!(json.contains(r#""batching":"episodes""#), "{json}");
        let d = Td3Params::default;
        let ep = Batching::Episodes;
        let no_memory = Td3Params {
            batching: ep,
            history_len: 0,
            ..d()
        };
        // Each named by its own setting, not by the batching they conflict with.
        assert_eq!(field_of(&no_memory), "history_len");
        let mlp = Td3Params {
            batching: ep,
            encoder: EncoderKind::Mlp,
            ..d()
        };
        assert_eq!(field_of(&mlp), "encoder");
        let c = Td3Params {
            batching: ep,
            ..d()
        }
        .check()
        .unwrap();
        assert!(c.check_episode_len(20).is_ok());
        assert!(matches!(
            c.check_episode_len(21),
            Err(Td3Error::EpisodeTooLong {
                len: 21,
                history_len: 20
            })
        ));
        assert!(d().check().unwrap().check_episode_len(1000).is_ok());
    }

    #[test]
    fn bounds_are_checked() {
        assert!(ActionBounds::new(vec![-1.0, 0.0], vec![1.0, 5.0]).is_ok());
        assert!(ActionBounds::new(vec![-1.0], vec![1.0, 2.0]).is_err());
        assert!(ActionBounds::new(vec![1.0], vec![1.0]).is_err());
        assert!(ActionBounds::new(vec![f32::NAN], vec![1.0]).is_err());
        assert!(ActionBounds::new(vec![], vec![]).is_err());
        let b = ActionBounds::uniform(2, -1.0, 3.0).unwrap();
        let mut a = [5.0, -2.0];
        b.clamp(&mut a);
        assert_eq!(a, [3.0, -1.0]);
    }
}
