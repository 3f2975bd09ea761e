//! Checkpoints and policy files: plain safetensors files (through `rl-core`'s [`Tensors`],
//! with a SHA-256 digest checked on reading), the JSON state in their `__metadata__`.
//!
//! A checkpoint holds every weight of the six networks (targets prefixed `target.`), the
//! Adam moments (`adam.actor.m.<name>`, `adam.critic.v.<name>`, ...), the replay buffer
//! (`buffer.*`, see [`ReplayBuffer::to_tensors`]) and, under the metadata key
//! [`CHECKPOINT_KEY`], the parameters, sizes, counters and RNG state. A policy file holds
//! the actor's weights and, under [`POLICY_KEY`], what acting needs.

use std::collections::BTreeMap;
use std::io::{Read, Write};

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rl_core::Tensors;
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, LearningRates, NET_NAMES, check_sizes, sorted_vars};
use crate::buffer::ReplayBuffer;
use crate::config::{ActionBounds, Td3Params};
use crate::error::{Result, Td3Error, corrupt};
use crate::nets::{Net, Role};
use crate::policy::Policy;

/// The metadata key of an agent checkpoint's JSON state.
pub const CHECKPOINT_KEY: &str = "td3.checkpoint";
/// The metadata key of a policy file's JSON state.
pub const POLICY_KEY: &str = "td3.policy";
const TARGET_PREFIX: &str = "target.";
const BUFFER_PREFIX: &str = "buffer.";

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RngState {
    seed: [u8; 32],
    stream: u64,
    word_pos: String,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }
    fn restore(&self) -> Result<ChaCha8Rng> {
        let pos: u128 = self
            .word_pos
            .parse()
            .map_err(|_| corrupt("bad RNG word position"))?;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointMeta {
    params: Td3Params,
    obs_dim: usize,
    bounds: ActionBounds,
    updates_done: u64,
    actor_adam_steps: u64,
    critic_adam_steps: u64,
    rng: RngState,
    /// The step sizes in use when saved.
    learning_rates: LearningRates,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PolicyMeta {
    params: Td3Params,
    obs_dim: usize,
    bounds: ActionBounds,
}

fn tensor_error(e: rl_core::RlError) -> Td3Error {
    corrupt(e.to_string())
}

fn insert_var(t: &mut Tensors, name: String, v: &Var) -> Result<()> {
    let data = v.as_tensor().flatten_all()?.to_vec1::<f32>()?;
    t.insert_f32(name, v.dims(), data).map_err(tensor_error)
}

/// Sets every variable of `vm` from the tensor `<prefix><name>` of `t`.
fn set_vars(vm: &VarMap, t: &Tensors, prefix: &str) -> Result<()> {
    for (name, v) in sorted_vars(vm, "") {
        let full = format!("{prefix}{name}");
        let data = t
            .f32s(&full, Some(v.dims()))
            .map_err(|e| Td3Error::Mismatch {
                reason: e.to_string(),
            })?;
        v.set(&Tensor::from_slice(data, v.dims(), &Device::Cpu)?)?;
    }
    Ok(())
}

/// Every tensor name must be one the owner reads: a file with extra tensors was written
/// for another configuration.
fn no_extra(t: &Tensors, expected: usize) -> Result<()> {
    if t.tensors().len() != expected {
        return Err(Td3Error::Mismatch {
            reason: format!(
                "the file holds {} tensors, the configuration {expected}",
                t.tensors().len()
            ),
        });
    }
    Ok(())
}

fn parse_json<T: serde::de::DeserializeOwned>(t: &Tensors, key: &str) -> Result<T> {
    t.json(key).map_err(|e| corrupt(format!("metadata: {e}")))
}

fn read_tensors<R: Read>(mut r: R) -> Result<Tensors> {
    let mut bytes = Vec::new();
    r.read_to_end(&mut bytes)?;
    Tensors::from_bytes(&bytes).map_err(tensor_error)
}

fn write_tensors<W: Write>(mut w: W, t: &Tensors) -> Result<()> {
    w.write_all(&t.to_bytes().map_err(tensor_error)?)?;
    w.flush()?;
    Ok(())
}

/// A policy file's tensors: the actor's variables and the JSON state.
pub(crate) fn policy_tensors(
    actor_vars: Vec<(String, Var)>,
    params: &Td3Params,
    obs_dim: usize,
    bounds: &ActionBounds,
) -> Result<Tensors> {
    let mut t = Tensors::new();
    for (name, v) in actor_vars {
        insert_var(&mut t, name, &v)?;
    }
    let meta = PolicyMeta {
        params: params.clone(),
        obs_dim,
        bounds: bounds.clone(),
    };
    t.set_json(POLICY_KEY, &meta).map_err(tensor_error)?;
    Ok(t)
}

impl Agent {
    /// The whole agent as tensors: weights, targets, Adam moments, the replay buffer, and
    /// the JSON state under [`CHECKPOINT_KEY`] (see [`Agent::save_checkpoint`]'s file layout in the crate docs).
    ///
    /// # Errors
    /// A candle error reading the weights (not expected for a valid agent).
    pub fn to_tensors(&self) -> Result<Tensors> {
        let mut t = Tensors::new();
        for (name, v) in sorted_vars(&self.online, "") {
            insert_var(&mut t, name, &v)?;
        }
        for (name, v) in sorted_vars(&self.target, "") {
            insert_var(&mut t, format!("{TARGET_PREFIX}{name}"), &v)?;
        }
        for (tag, opt) in [("actor", &self.actor_opt), ("critic", &self.critic_opt)] {
            for (k, (name, v)) in opt.vars.iter().enumerate() {
                let dims = v.dims();
                t.insert_f32(format!("adam.{tag}.m.{name}"), dims, opt.m[k].clone())
                    .map_err(tensor_error)?;
                t.insert_f32(format!("adam.{tag}.v.{name}"), dims, opt.v[k].clone())
                    .map_err(tensor_error)?;
            }
        }
        t.nest(BUFFER_PREFIX, self.buffer.to_tensors()?);
        let meta = CheckpointMeta {
            params: self.config.params().clone(),
            obs_dim: self.obs_dim,
            bounds: self.bounds.clone(),
            updates_done: self.updates,
            actor_adam_steps: self.actor_opt.step,
            critic_adam_steps: self.critic_opt.step,
            rng: RngState::of(&self.rng),
            learning_rates: self.learning_rates(),
        };
        t.set_json(CHECKPOINT_KEY, &meta).map_err(tensor_error)?;
        Ok(t)
    }

    /// Restores an agent from [`Agent::to_tensors`]; training continues exactly as if it had
    /// not been interrupted.
    ///
    /// # Errors
    /// [`Td3Error::Corrupt`] for a malformed state, [`Td3Error::Mismatch`] for tensors that do
    /// not fit the stored configuration, or the parameter checks' errors.
    pub fn from_tensors(t: &Tensors) -> Result<Self> {
        let meta: CheckpointMeta = parse_json(t, CHECKPOINT_KEY)?;
        let config = meta.params.check()?;
        let mut agent = Self::new(config, meta.obs_dim, meta.bounds)?;
        set_vars(&agent.online, t, "")?;
        set_vars(&agent.target, t, TARGET_PREFIX)?;
        let mut count = 2 * sorted_vars(&agent.online, "").len();
        for (tag, opt) in [
            ("actor", &mut agent.actor_opt),
            ("critic", &mut agent.critic_opt),
        ] {
            for k in 0..opt.vars.len() {
                let (name, v) = &opt.vars[k];
                let dims = v.dims().to_vec();
                let read = |which: &str| -> Result<Vec<f32>> {
                    Ok(t.f32s(&format!("adam.{tag}.{which}.{name}"), Some(&dims))
                        .map_err(|e| Td3Error::Mismatch {
                            reason: e.to_string(),
                        })?
                        .to_vec())
                };
                opt.m[k] = read("m")?;
                opt.v[k] = read("v")?;
                count += 2;
            }
        }
        let buffer = t.unnest(BUFFER_PREFIX);
        count += buffer.tensors().len();
        agent.buffer = ReplayBuffer::from_tensors(&buffer)?;
        if (agent.buffer.obs_dim(), agent.buffer.act_dim()) != (agent.obs_dim, agent.act_dim()) {
            return Err(Td3Error::Mismatch {
                reason: "the stored replay buffer has other sizes than the agent".into(),
            });
        }
        no_extra(t, count)?;
        agent.actor_opt.step = meta.actor_adam_steps;
        agent.critic_opt.step = meta.critic_adam_steps;
        agent.updates = meta.updates_done;
        agent.rng = meta.rng.restore()?;
        agent.set_learning_rates(meta.learning_rates)?;
        Ok(agent)
    }

    /// Writes [`Agent::to_tensors`] as a safetensors file.
    ///
    /// # Errors
    /// As [`Agent::to_tensors`], or the writer's IO error.
    pub fn save_checkpoint<W: Write>(&self, w: W) -> Result<()> {
        write_tensors(w, &self.to_tensors()?)
    }

    /// Reads a file written by [`Agent::save_checkpoint`] (digest checked).
    ///
    /// # Errors
    /// As [`Agent::from_tensors`]; [`Td3Error::Corrupt`] when the file is not a readable
    /// safetensors file or fails its digest.
    pub fn load_checkpoint<R: Read>(r: R) -> Result<Self> {
        Self::from_tensors(&read_tensors(r)?)
    }

    /// The actor's weights, the configuration and the bounds (everything [`Policy`] needs to
    /// act) as tensors; the JSON state under [`POLICY_KEY`].
    ///
    /// # Errors
    /// A candle error reading the weights.
    pub fn policy_tensors(&self) -> Result<Tensors> {
        policy_tensors(
            sorted_vars(&self.online, "actor."),
            self.config.params(),
            self.obs_dim,
            &self.bounds,
        )
    }

    /// The deterministic policy, detached from the agent (the same weights as
    /// [`Agent::write_policy`] writes).
    ///
    /// # Errors
    /// A candle error copying the weights.
    pub fn export(&self) -> Result<Policy> {
        Policy::from_tensors(&self.policy_tensors()?)
    }

    /// Writes [`Agent::policy_tensors`] as a safetensors file, read by [`Policy::read`].
    ///
    /// # Errors
    /// As [`Agent::policy_tensors`], or the writer's IO error.
    pub fn write_policy<W: Write>(&self, w: W) -> Result<()> {
        write_tensors(w, &self.policy_tensors()?)
    }

    /// Online (`target = false`) or target network variables as name -> tensor (detached
    /// copies), for inspection and tests.
    ///
    /// # Errors
    /// A candle error copying a variable.
    pub fn named_weights(&self, target: bool) -> Result<BTreeMap<String, Tensor>> {
        let vm = if target { &self.target } else { &self.online };
        sorted_vars(vm, "")
            .into_iter()
            .map(|(k, v)| Ok((k, v.as_detached_tensor().copy()?)))
            .collect()
    }
}

impl Policy {
    /// A policy from [`Agent::policy_tensors`].
    ///
    /// # Errors
    /// [`Td3Error::Corrupt`] for malformed metadata, [`Td3Error::Mismatch`] for weights that
    /// do not fit it, the parameter checks' errors, and a size error for absurd sizes
    /// (refused before anything is allocated).
    pub fn from_tensors(t: &Tensors) -> Result<Self> {
        let meta: PolicyMeta = parse_json(t, POLICY_KEY)?;
        let config = meta.params.check()?;
        meta.bounds.check()?;
        check_sizes(config.params(), meta.obs_dim, &meta.bounds, &[Role::Actor])?;
        let vm = VarMap::new();
        let actor = Net::new(
            &vm,
            NET_NAMES[0],
            Role::Actor,
            config.params(),
            meta.obs_dim,
            &meta.bounds,
            &mut ChaCha8Rng::seed_from_u64(0),
        )?;
        set_vars(&vm, t, "")?;
        no_extra(t, sorted_vars(&vm, "").len())?;
        Ok(Self::from_parts(
            config,
            meta.obs_dim,
            meta.bounds,
            actor,
            vm,
        ))
    }

    /// Reads a policy file written by [`Agent::write_policy`] (digest checked).
    ///
    /// # Errors
    /// As [`Policy::from_tensors`]; [`Td3Error::Corrupt`] when the file is not a readable
    /// safetensors file or fails its digest.
    pub fn read<R: Read>(r: R) -> Result<Self> {
        Self::from_tensors(&read_tensors(r)?)
    }
}
