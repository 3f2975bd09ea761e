//! The TD3 agent: six networks, two optimisers, the update, acting, and checkpoints.

use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Write};

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::adam::{Adam, AdamParams};
use crate::buffer::{Batch, EpisodeBatch, History, ReplayBuffer};
use crate::bytes::{ByteReader, ByteWriter};
use crate::config::{ActionBounds, Batching, Td3Config, Td3Params};
use crate::error::{Result, Td3Error, check_finite, check_len, corrupt};
use crate::nets::{EpisodeLayout, GradMode, Net, Packing, Role, param_count};

/// What one [`Agent::update`] did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct UpdateStats {
    /// Sum of the two critics' mean squared TD errors.
    pub critic_loss: f32,
    /// `-Q1(o, mu(o, h), h).mean()` when this update included the delayed actor step.
    pub actor_loss: Option<f32>,
    /// Mean of `Q1(o, a, h)` over the batch (before the critic step).
    pub q_mean: f32,
    /// Zero-based index of this update.
    pub update_index: u64,
}

const NET_NAMES: [&str; 3] = ["actor", "critic1", "critic2"];
const CKPT_MAGIC: &[u8; 8] = b"TD3CKPT1";
const POLICY_MAGIC: &[u8; 8] = b"TD3POLI1";
const TARGET_PREFIX: &str = "target.";
/// Largest accepted observation or action size.
const MAX_DIM: usize = 1 << 20;
/// Largest accepted parameter count of actor + two critics (1 GiB of `f32`).
const MAX_PARAMS: u128 = 1 << 28;
/// Largest `batch_size * history_len * (obs_dim + act_dim)`: one sampled batch's history
/// windows (two f32 arrays of that many entries, 1 GiB each at the limit).
const MAX_BATCH_HISTORY: u128 = 1 << 28;

fn lock(vm: &VarMap) -> std::sync::MutexGuard<'_, HashMap<String, Var>> {
    // A poisoned lock only means another thread panicked; the map itself is intact.
    vm.data().lock().unwrap_or_else(|e| e.into_inner())
}

/// Name-sorted `(name, var)` pairs of `vm` whose name starts with `prefix`.
fn sorted_vars(vm: &VarMap, prefix: &str) -> Vec<(String, Var)> {
    let mut v: Vec<(String, Var)> = lock(vm)
        .iter()
        .filter(|(k, _)| k.starts_with(prefix))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Builds the three networks named actor/critic1/critic2 in `vm`.
fn build_nets(
    vm: &VarMap,
    p: &Td3Params,
    obs_dim: usize,
    bounds: &ActionBounds,
    rng: &mut ChaCha8Rng,
) -> Result<[Net; 3]> {
    Ok([
        Net::new(vm, NET_NAMES[0], Role::Actor, p, obs_dim, bounds, rng)?,
        Net::new(vm, NET_NAMES[1], Role::Critic, p, obs_dim, bounds, rng)?,
        Net::new(vm, NET_NAMES[2], Role::Critic, p, obs_dim, bounds, rng)?,
    ])
}

/// `y = r + gamma (1 - terminated) min(q1, q2)`, the clipped double-Q backup.
pub(crate) fn clipped_double_q_backup(
    reward: &Tensor,
    terminated: &Tensor,
    q1: &Tensor,
    q2: &Tensor,
    gamma: f64,
) -> Result<Tensor> {
    let not_done = terminated.affine(-1.0, 1.0)?;
    Ok((reward + (q1.minimum(q2)? * not_done)?.affine(gamma, 0.0)?)?.detach())
}

/// The `n`-step targets of an episode batch (see [`Td3Params::n_step`]): `reward`,
/// `terminated` and the bootstrap values `v` (`min(Q'_1, Q'_2)` at each transition's next
/// step) are per transition, episode after episode, with the episodes' lengths in
/// `segments`. Sums run in `f64`.
pub(crate) fn n_step_targets(
    reward: &[f32],
    terminated: &[f32],
    v: &[f32],
    segments: &[usize],
    gamma: f64,
    n: usize,
) -> Vec<f32> {
    let mut y = Vec::with_capacity(reward.len());
    let mut start = 0;
    for &len in segments {
        for t in 0..len {
            let m = n.min(len - t);
            let (mut sum, mut discount) = (0.0f64, 1.0f64);
            for j in 0..m {
                sum += discount * f64::from(reward[start + t + j]);
                discount *= gamma;
            }
            let last = start + t + m - 1;
            sum += discount * (1.0 - f64::from(terminated[last])) * f64::from(v[last]);
            y.push(sum as f32);
        }
        start += len;
    }
    y
}

/// Target policy smoothing: `clip(a + clip(noise, -c, c), low, high)`.
pub(crate) fn smooth_action(
    a: &Tensor,
    noise: &Tensor,
    clip: f64,
    low: &Tensor,
    high: &Tensor,
) -> Result<Tensor> {
    let n = noise.clamp(-clip as f32, clip as f32)?;
    Ok((a + n)?.broadcast_maximum(low)?.broadcast_minimum(high)?)
}

/// `target <- rho target + (1 - rho) online` on the target's storage, bit for bit what
/// `target.affine(rho, 0) + online.affine(1 - rho, 0)` gives.
struct PolyakOp {
    rho: f32,
    one_minus_rho: f32,
}

impl candle_core::InplaceOp2 for PolyakOp {
    fn name(&self) -> &'static str {
        "polyak"
    }

    fn cpu_fwd(
        &self,
        t: &mut candle_core::CpuStorage,
        tl: &candle_core::Layout,
        o: &candle_core::CpuStorage,
        ol: &candle_core::Layout,
    ) -> candle_core::Result<()> {
        let (Some((t0, t1)), Some((o0, o1))) = (tl.contiguous_offsets(), ol.contiguous_offsets())
        else {
            candle_core::bail!("polyak: variables must be contiguous");
        };
        let candle_core::CpuStorage::F32(t) = t else {
            candle_core::bail!("polyak: variables must be f32");
        };
        let o = &o.as_slice::<f32>()?[o0..o1];
        let t = &mut t[t0..t1];
        if t.len() != o.len() {
            candle_core::bail!("polyak: target and online variables differ in size");
        }
        crate::kernels::polyak(t, o, self.rho, self.one_minus_rho);
        Ok(())
    }
}

/// The memory-branch inputs of a batch.
enum MemoryInput {
    /// Per-transition windows `h_t` and `h_{t+1}`, packed ([`Batching::Windows`]).
    Windows {
        hist: Tensor,
        pack: Packing,
        next_hist: Tensor,
        next_pack: Packing,
    },
    /// The pairs of whole episodes, one recurrent pass each ([`Batching::Episodes`]).
    Episodes {
        pairs: Tensor,
        layout: EpisodeLayout,
    },
}

/// Which history of a transition a memory branch reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Hist {
    /// `h_t`, for the online networks.
    Current,
    /// `h_{t+1}`, for the TD target.
    Next,
}

/// Batch arrays as tensors.
struct BatchTensors {
    size: usize,
    obs: Tensor,
    action: Tensor,
    reward: Tensor,
    next_obs: Tensor,
    terminated: Tensor,
    mem: MemoryInput,
}

impl BatchTensors {
    /// The transition part of `b` with the given memory inputs.
    fn with_memory(b: &Batch, mem: MemoryInput) -> Result<Self> {
        let dev = &Device::Cpu;
        let (n, od, ad) = (b.size, b.obs_dim, b.act_dim);
        Ok(Self {
            size: n,
            obs: Tensor::from_slice(&b.obs, (n, od), dev)?,
            action: Tensor::from_slice(&b.action, (n, ad), dev)?,
            reward: Tensor::from_slice(&b.reward, n, dev)?,
            next_obs: Tensor::from_slice(&b.next_obs, (n, od), dev)?,
            terminated: Tensor::from_slice(&b.terminated, n, dev)?,
            mem,
        })
    }

    /// A window batch ([`Batching::Windows`]).
    fn new(b: &Batch) -> Result<Self> {
        let dev = &Device::Cpu;
        let (l, d) = (b.history_len, b.obs_dim + b.act_dim);
        let pack = Packing::new(&b.hist_len, l);
        let next_pack = Packing::new(&b.next_hist_len, l);
        let hist = Tensor::from_vec(pack.pack(&b.hist, d), (pack.total_rows(), d), dev)?;
        let next_hist = Tensor::from_vec(
            next_pack.pack(&b.next_hist, d),
            (next_pack.total_rows(), d),
            dev,
        )?;
        let mem = MemoryInput::Windows {
            hist,
            pack,
            next_hist,
            next_pack,
        };
        Self::with_memory(b, mem)
    }

    /// An episode batch ([`Batching::Episodes`]) for history length `l`: every episode must
    /// be at most `l` long, else [`Td3Error::EpisodeTooLong`].
    fn episodes(eb: &EpisodeBatch, l: usize) -> Result<Self> {
        let b = &eb.transitions;
        if let Some(&len) = eb.episode_len.iter().find(|&&len| len > l) {
            return Err(Td3Error::EpisodeTooLong {
                len,
                history_len: l,
            });
        }
        let total: usize = eb.episode_len.iter().sum();
        if eb.episode_len.contains(&0) || total != b.size {
            return Err(Td3Error::DimensionMismatch {
                what: "episode lengths (each >= 1) summed",
                expected: b.size,
                got: total,
            });
        }
        let (od, ad) = (b.obs_dim, b.act_dim);
        let d = od + ad;
        // Row k: the pair (o_t, a_t) of transition k; the last row: the zero pair.
        let mut pairs = Vec::with_capacity((b.size + 1) * d);
        for k in 0..b.size {
            pairs.extend_from_slice(&b.obs[k * od..(k + 1) * od]);
            pairs.extend_from_slice(&b.action[k * ad..(k + 1) * ad]);
        }
        pairs.extend(std::iter::repeat_n(0.0, d));
        let layout = EpisodeLayout::new(&eb.episode_len, l)?;
        let pairs = Tensor::from_vec(pairs, (b.size + 1, d), &Device::Cpu)?;
        Self::with_memory(b, MemoryInput::Episodes { pairs, layout })
    }

    /// Memory-branch features of `net` for `h_t` or `h_{t+1}` of every transition.
    fn memory(&self, net: &Net, which: Hist, mode: GradMode) -> Result<Option<Tensor>> {
        match &self.mem {
            MemoryInput::Windows {
                hist,
                pack,
                next_hist,
                next_pack,
            } => match which {
                Hist::Current => net.memory(hist, pack, mode),
                Hist::Next => net.memory(next_hist, next_pack, mode),
            },
            MemoryInput::Episodes { pairs, layout } => Ok(net
                .episode_memory(pairs, layout, mode)?
                .map(|(cur, next)| match which {
                    Hist::Current => cur,
                    Hist::Next => next,
                })),
        }
    }
}

/// Deterministic actions of `net` for a batch of (observation, history) pairs.
fn policy_actions(
    net: &Net,
    l: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: &[&[f32]],
    histories: &[&History],
) -> Result<Vec<Vec<f32>>> {
    if obs.is_empty() {
        check_len("histories", 0, histories.len())?;
        return Ok(vec![]);
    }
    let rows = Rows::pack(l, obs_dim, act_dim, obs, histories, None)?;
    Ok(rows.forward(net)?.to_vec2::<f32>()?)
}

/// (observation, history[, action]) rows packed once as network inputs, at least one row;
/// [`Rows::forward`] runs a net on them: the actor without actions (`[n, act_dim]`), a
/// critic with them (`[n]`).
struct Rows {
    obs: Tensor,
    act: Option<Tensor>,
    hist: Tensor,
    pack: Packing,
}

impl Rows {
    fn forward(&self, net: &Net) -> Result<Tensor> {
        net.forward(
            &self.obs,
            self.act.as_ref(),
            &self.hist,
            &self.pack,
            GradMode::Detached,
        )
    }

    fn pack(
        l: usize,
        obs_dim: usize,
        act_dim: usize,
        obs: &[&[f32]],
        histories: &[&History],
        actions: Option<&[&[f32]]>,
    ) -> Result<Self> {
        check_len("histories", obs.len(), histories.len())?;
        let n = obs.len();
        let act = match actions {
            Some(acts) => {
                check_len("actions", n, acts.len())?;
                let mut flat = Vec::with_capacity(n * act_dim);
                for a in acts {
                    check_len("action", act_dim, a.len())?;
                    check_finite("action", a)?;
                    flat.extend_from_slice(a);
                }
                Some(Tensor::from_vec(flat, (n, act_dim), &Device::Cpu)?)
            }
            None => None,
        };
        let d = obs_dim + act_dim;
        let mut o = Vec::with_capacity(n * obs_dim);
        let mut h = vec![0.0f32; n * l * d];
        let mut lens = Vec::with_capacity(n);
        for (k, (ob, hi)) in obs.iter().zip(histories).enumerate() {
            check_len("observation", obs_dim, ob.len())?;
            check_finite("observation", ob)?;
            check_len("history observation", obs_dim, hi.obs_dim())?;
            check_len("history action", act_dim, hi.act_dim())?;
            o.extend_from_slice(ob);
            lens.push(hi.write_window(l, &mut h[k * l * d..(k + 1) * l * d]));
        }
        let o = Tensor::from_vec(o, (n, obs_dim), &Device::Cpu)?;
        let pack = Packing::new(&lens, l);
        let h = Tensor::from_vec(pack.pack(&h, d), (pack.total_rows(), d), &Device::Cpu)?;
        Ok(Rows {
            obs: o,
            act,
            hist: h,
            pack,
        })
    }
}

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
    /// The step sizes in use when saved (absent in checkpoints from before schedules:
    /// the configured ones).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    learning_rates: Option<LearningRates>,
}

/// The twin critics' value estimates for one (observation, history, action) row
/// ([`Agent::q_values`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QValues {
    /// The first critic's estimate (the one the actor ascends).
    pub q1: f64,
    /// The second critic's estimate.
    pub q2: f64,
}

/// The Adam step sizes of the actor and of the twin critics
/// ([`Agent::learning_rates`], [`Agent::set_learning_rates`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearningRates {
    /// The actor's step size.
    pub actor: f64,
    /// The critics' step size.
    pub critic: f64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PolicyMeta {
    params: Td3Params,
    obs_dim: usize,
    bounds: ActionBounds,
}

/// Serialises `(name, shape, data)` entries in the safetensors format (F32, sorted by name).
fn safetensors_bytes(entries: &BTreeMap<String, (Vec<usize>, Vec<f32>)>) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut off = 0usize;
    for (name, (shape, data)) in entries {
        let end = off + 4 * data.len();
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [off, end]}),
        );
        off = end;
    }
    let mut h = serde_json::Value::Object(header).to_string().into_bytes();
    // Pad the header with spaces to 8-byte alignment, as the reference writer does.
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut w = ByteWriter::default();
    w.u64(h.len() as u64);
    w.buf.extend_from_slice(&h);
    for (_, data) in entries.values() {
        w.f32s(data);
    }
    w.buf
}

fn var_entry(v: &Var) -> Result<(Vec<usize>, Vec<f32>)> {
    Ok((
        v.dims().to_vec(),
        v.as_tensor().flatten_all()?.to_vec1::<f32>()?,
    ))
}

/// Loads safetensors bytes into a name -> tensor map, as a typed error when malformed.
fn load_safetensors(bytes: &[u8]) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load_buffer(bytes, &Device::Cpu)
        .map_err(|e| corrupt(format!("weights: {e}")))
}

/// Takes `name` from `map` as F32 data of the given shape.
fn take_tensor(map: &mut HashMap<String, Tensor>, name: &str, dims: &[usize]) -> Result<Tensor> {
    let t = map.remove(name).ok_or_else(|| Td3Error::Mismatch {
        reason: format!("missing tensor `{name}`"),
    })?;
    if t.dims() != dims || t.dtype() != candle_core::DType::F32 {
        return Err(Td3Error::Mismatch {
            reason: format!(
                "tensor `{name}`: expected F32 {dims:?}, found {:?} {:?}",
                t.dtype(),
                t.dims()
            ),
        });
    }
    Ok(t)
}

fn no_extra(map: &HashMap<String, Tensor>) -> Result<()> {
    if let Some(name) = map.keys().min() {
        return Err(Td3Error::Mismatch {
            reason: format!("unexpected tensor `{name}`"),
        });
    }
    Ok(())
}

fn write_framed<W: Write>(mut w: W, magic: &[u8; 8], meta: &[u8], weights: &[u8]) -> Result<()> {
    let mut b = ByteWriter::default();
    b.buf.extend_from_slice(magic);
    b.bytes(meta);
    b.bytes(weights);
    w.write_all(&b.buf)?;
    w.flush()?;
    Ok(())
}

fn read_framed<R: Read>(mut r: R, magic: &[u8; 8]) -> Result<(Vec<u8>, Vec<u8>)> {
    let mut data = Vec::new();
    r.read_to_end(&mut data)?;
    let mut rd = ByteReader::new(&data);
    if rd.take(8)? != magic {
        return Err(corrupt("bad magic: not a td3 checkpoint of this kind"));
    }
    let meta = rd.bytes()?.to_vec();
    let weights = rd.bytes()?.to_vec();
    if !rd.is_at_end() {
        return Err(corrupt("trailing bytes"));
    }
    Ok((meta, weights))
}

/// A memory-based TD3 agent: actor `mu`, twin critics `Q1`, `Q2`, their targets, and Adam.
pub struct Agent {
    config: Td3Config,
    obs_dim: usize,
    bounds: ActionBounds,
    nets: [Net; 3],
    targets: [Net; 3],
    online: VarMap,
    target: VarMap,
    actor_opt: Adam,
    critic_opt: Adam,
    rng: ChaCha8Rng,
    updates: u64,
    low: Tensor,
    high: Tensor,
}

impl std::fmt::Debug for Agent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agent")
            .field("config", &self.config)
            .field("obs_dim", &self.obs_dim)
            .field("bounds", &self.bounds)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

/// Dimension and parameter-count limits shared by [`Agent::new`] and [`Policy::load`]: they
/// keep corrupt checkpoints and absurd configurations from requesting huge allocations.
fn check_sizes(p: &Td3Params, obs_dim: usize, bounds: &ActionBounds, roles: &[Role]) -> Result<()> {
    for (field, v) in [("obs_dim", obs_dim), ("act_dim", bounds.dim())] {
        if v == 0 || v > MAX_DIM {
            return Err(Td3Error::InvalidParameter {
                field,
                value: v.to_string(),
                expected: "in 1..=1048576",
            });
        }
    }
    let total: u128 = roles
        .iter()
        .map(|&r| param_count(p, obs_dim, bounds.dim(), r))
        .sum();
    if total > MAX_PARAMS {
        return Err(Td3Error::InvalidParameter {
            field: "hidden",
            value: format!("{total} parameters per network set"),
            expected: "networks with at most 2^28 parameters in all",
        });
    }
    Ok(())
}

impl Agent {
    /// A fresh agent; weights and all later noise come from `ChaCha8Rng::seed_from_u64(seed)`.
    /// Targets start as exact copies of the online networks.
    pub fn new(config: Td3Config, obs_dim: usize, bounds: ActionBounds) -> Result<Self> {
        bounds.check()?;
        check_sizes(
            config.params(),
            obs_dim,
            &bounds,
            &[Role::Actor, Role::Critic, Role::Critic],
        )?;
        let history = config.params().batch_size as u128
            * config.params().history_len as u128
            * (obs_dim + bounds.dim()) as u128;
        if history > MAX_BATCH_HISTORY {
            return Err(Td3Error::InvalidParameter {
                field: "batch_size",
                value: format!("{history} history entries per batch"),
                expected: "batch_size * history_len * (obs_dim + act_dim) <= 2^28",
            });
        }
        let p = config.params().clone();
        let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
        let online = VarMap::new();
        let nets = build_nets(&online, &p, obs_dim, &bounds, &mut rng)?;
        let target = VarMap::new();
        // Target weights are overwritten by the hard copy, so their draws use a throwaway RNG
        // and do not shift the agent's stream.
        let targets = build_nets(
            &target,
            &p,
            obs_dim,
            &bounds,
            &mut ChaCha8Rng::seed_from_u64(0),
        )?;
        let adam = |lr, weight_decay| AdamParams {
            lr,
            beta1: p.adam_beta1,
            beta2: p.adam_beta2,
            eps: p.adam_eps,
            weight_decay,
        };
        let actor_opt = Adam::new(
            sorted_vars(&online, "actor."),
            adam(p.actor_lr, p.actor_weight_decay),
        );
        let critic_opt = Adam::new(
            sorted_vars(&online, "critic"),
            adam(p.critic_lr, p.critic_weight_decay),
        );
        let ad = bounds.dim();
        let low = Tensor::from_slice(&bounds.low, (1, ad), &Device::Cpu)?;
        let high = Tensor::from_slice(&bounds.high, (1, ad), &Device::Cpu)?;
        let agent = Self {
            config,
            obs_dim,
            bounds,
            nets,
            targets,
            online,
            target,
            actor_opt,
            critic_opt,
            rng,
            updates: 0,
            low,
            high,
        };
        agent.soft_update(0.0, "")?;
        Ok(agent)
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.bounds.dim()
    }
    /// The checked configuration.
    pub fn config(&self) -> &Td3Config {
        &self.config
    }
    /// The action bounds.
    pub fn bounds(&self) -> &ActionBounds {
        &self.bounds
    }
    /// Updates performed so far.
    pub fn updates_done(&self) -> u64 {
        self.updates
    }
    /// A fresh acting window sized for this agent.
    pub fn new_history(&self) -> History {
        History::new(self.obs_dim, self.act_dim(), self.config.history_len())
    }

    /// `target <- rho target + (1 - rho) online` for every target variable whose name starts
    /// with `prefix`, matched by name (`rho = 0` is a hard copy).
    fn soft_update(&self, rho: f64, prefix: &str) -> Result<()> {
        let online = lock(&self.online);
        for (name, t) in lock(&self.target)
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
        {
            let o = online.get(name).ok_or_else(|| Td3Error::Mismatch {
                reason: format!("target variable `{name}` has no online counterpart"),
            })?;
            if rho == 0.0 {
                t.set(o.as_tensor())?;
            } else {
                // In place on the target's storage, no temporaries.
                let op = PolyakOp {
                    rho: rho as f32,
                    one_minus_rho: (1.0 - rho) as f32,
                };
                t.as_tensor().inplace_op2(o.as_tensor(), &op)?;
            }
        }
        Ok(())
    }

    /// The action for `obs` given the current episode's `history` (the pairs before `obs`).
    /// With `explore`, adds `N(0, act_noise)` noise from the agent's RNG; always clipped to
    /// the bounds.
    pub fn act(&mut self, obs: &[f32], history: &History, explore: bool) -> Result<Vec<f32>> {
        let l = self.config.history_len();
        let mut a = policy_actions(
            &self.nets[0],
            l,
            self.obs_dim,
            self.act_dim(),
            &[obs],
            &[history],
        )?
        .pop()
        // One input row gives one output row.
        .expect("one action");
        if explore {
            let sd = self.config.params().act_noise;
            let normal = Normal::new(0.0, sd).map_err(|_| Td3Error::InvalidParameter {
                field: "act_noise",
                value: sd.to_string(),
                expected: "finite and >= 0",
            })?;
            for x in &mut a {
                *x += normal.sample(&mut self.rng) as f32;
            }
        }
        self.bounds.clamp(&mut a);
        Ok(a)
    }

    /// Deterministic actions for many (observation, history) pairs at once.
    pub fn act_batch(&self, obs: &[&[f32]], histories: &[&History]) -> Result<Vec<Vec<f32>>> {
        let l = self.config.history_len();
        policy_actions(
            &self.nets[0],
            l,
            self.obs_dim,
            self.act_dim(),
            obs,
            histories,
        )
    }

    /// The twin critics' estimates `Q1(h, o, a)`, `Q2(h, o, a)` for many (observation,
    /// history, action) rows at once: a diagnostic, e.g. to compare the critics' action
    /// gradient (by finite differences) with the true one of a known model. Actions are
    /// taken as given (not clipped); each must have [`Agent::act_dim`] finite entries.
    pub fn q_values(
        &self,
        obs: &[&[f32]],
        histories: &[&History],
        actions: &[&[f32]],
    ) -> Result<Vec<QValues>> {
        if obs.is_empty() {
            check_len("histories", 0, histories.len())?;
            check_len("actions", 0, actions.len())?;
            return Ok(vec![]);
        }
        let l = self.config.history_len();
        let (od, ad) = (self.obs_dim, self.act_dim());
        // Packed once for both critics.
        let rows = Rows::pack(l, od, ad, obs, histories, Some(actions))?;
        let q1 = rows.forward(&self.nets[1])?.to_vec1::<f32>()?;
        let q2 = rows.forward(&self.nets[2])?.to_vec1::<f32>()?;
        Ok(q1
            .iter()
            .zip(&q2)
            .map(|(&a, &b)| QValues {
                q1: a as f64,
                q2: b as f64,
            })
            .collect())
    }

    /// A uniformly random action within the bounds, from the agent's RNG (warm-up).
    pub fn random_action(&mut self) -> Vec<f32> {
        let b = &self.bounds;
        b.low
            .iter()
            .zip(&b.high)
            .map(|(&l, &h)| l + (h - l) * self.rng.random::<f32>())
            .collect()
    }

    /// The TD target `y` for a batch, with the given smoothing noise `[B * act_dim]`
    /// (before clipping). No autograd.
    fn td_target(
        &self,
        t: &BatchTensors,
        noise: &Tensor,
        episodes: Option<&EpisodeBatch>,
    ) -> Result<Tensor> {
        let p = self.config.params();
        let [ta, tq1, tq2] = &self.targets;
        let det = GradMode::Detached;
        let m = t.memory(ta, Hist::Next, det)?;
        let a2 = ta.head(&t.next_obs, None, m.as_ref(), det)?;
        let a2 = smooth_action(&a2, noise, p.noise_clip, &self.low, &self.high)?;
        let m = t.memory(tq1, Hist::Next, det)?;
        let q1 = tq1.head(&t.next_obs, Some(&a2), m.as_ref(), det)?;
        let m = t.memory(tq2, Hist::Next, det)?;
        let q2 = tq2.head(&t.next_obs, Some(&a2), m.as_ref(), det)?;
        match episodes {
            Some(eb) if p.n_step > 1 => {
                let v = q1.minimum(&q2)?.flatten_all()?.to_vec1::<f32>()?;
                let y = n_step_targets(
                    &eb.transitions.reward,
                    &eb.transitions.terminated,
                    &v,
                    &eb.episode_len,
                    p.gamma,
                    p.n_step,
                );
                Ok(Tensor::from_vec(y, q1.shape(), &Device::Cpu)?)
            }
            _ => clipped_double_q_backup(&t.reward, &t.terminated, &q1, &q2, p.gamma),
        }
    }

    /// One TD3 update on a mini-batch sampled from `buffer` with the agent's RNG: the twin
    /// critic step every call; the actor step and Polyak averaging of all three targets when
    /// `update_index % policy_delay == 0`.
    ///
    /// With [`Batching::Windows`] the batch is `batch_size` transitions with their windows
    /// ([`ReplayBuffer::sample_batch`]); with [`Batching::Episodes`] it is every step of
    /// whole episodes ([`ReplayBuffer::sample_episodes`]), about `batch_size` transitions,
    /// and a sampled episode longer than `history_len` is a [`Td3Error::EpisodeTooLong`].
    ///
    /// A [`Td3Error::NonFiniteLoss`] names the update index; after an actor-loss failure the
    /// critics of that update have already stepped, so treat the agent as diverged (reload a
    /// checkpoint) rather than continuing.
    pub fn update(&mut self, buffer: &ReplayBuffer) -> Result<UpdateStats> {
        check_len("buffer observation", self.obs_dim, buffer.obs_dim())?;
        check_len("buffer action", self.act_dim(), buffer.act_dim())?;
        let p = self.config.params();
        let (bs, l, batching) = (p.batch_size, p.history_len, p.batching);
        match batching {
            Batching::Windows => {
                let batch = buffer.sample_batch(bs, l, &mut self.rng)?;
                self.update_on_windows(&batch)
            }
            Batching::Episodes => {
                let batch = buffer.sample_episodes(bs, &mut self.rng)?;
                self.update_on_episodes(&batch)
            }
        }
    }

    /// The update of [`Agent::update`] on a given window batch (test hook).
    pub(crate) fn update_on_windows(&mut self, batch: &Batch) -> Result<UpdateStats> {
        check_len(
            "batch history length",
            self.config.history_len(),
            batch.history_len,
        )?;
        self.update_on(|| BatchTensors::new(batch), batch.size, None)
    }

    /// The update of [`Agent::update`] on a given episode batch (test hook).
    pub(crate) fn update_on_episodes(&mut self, batch: &EpisodeBatch) -> Result<UpdateStats> {
        let l = self.config.history_len();
        self.update_on(
            || BatchTensors::episodes(batch, l),
            batch.transitions.size,
            Some(batch),
        )
    }

    /// Draws the smoothing noise for `size` transitions, then builds the batch tensors and
    /// runs the TD3 steps on them.
    fn update_on(
        &mut self,
        tensors: impl FnOnce() -> Result<BatchTensors>,
        size: usize,
        episodes: Option<&EpisodeBatch>,
    ) -> Result<UpdateStats> {
        let p = self.config.params().clone();
        let idx = self.updates;
        let normal = Normal::new(0.0, p.target_noise).map_err(|_| Td3Error::InvalidParameter {
            field: "target_noise",
            value: p.target_noise.to_string(),
            expected: "finite and >= 0",
        })?;
        let noise: Vec<f32> = (0..size * self.act_dim())
            .map(|_| normal.sample(&mut self.rng) as f32)
            .collect();
        let noise = Tensor::from_vec(noise, (size, self.act_dim()), &Device::Cpu)?;
        let t = tensors()?;
        check_len("batch size", size, t.size)?;
        let y = self.td_target(&t, &noise, episodes)?;

        let [actor, q1n, q2n] = &self.nets;
        let track = GradMode::Track;
        let m1 = t.memory(q1n, Hist::Current, track)?;
        let q1 = q1n.head(&t.obs, Some(&t.action), m1.as_ref(), track)?;
        let m2 = t.memory(q2n, Hist::Current, track)?;
        let q2 = q2n.head(&t.obs, Some(&t.action), m2.as_ref(), track)?;
        let loss = ((&q1 - &y)?.sqr()?.mean_all()? + (&q2 - &y)?.sqr()?.mean_all()?)?;
        let critic_loss = loss.to_scalar::<f32>()?;
        if !critic_loss.is_finite() {
            return Err(Td3Error::NonFiniteLoss {
                which: "critic",
                update_index: idx,
            });
        }
        let q_mean = q1.mean_all()?.to_scalar::<f32>()?;
        let grads = loss.backward()?;
        self.critic_opt.step(&grads)?;

        let mut actor_loss = None;
        if idx.is_multiple_of(p.policy_delay as u64) {
            // The critic is a fixed function here: its memory branch runs without autograd and
            // its other weights are constants, so gradients reach only the actor.
            let mem_q = t.memory(q1n, Hist::Current, GradMode::Detached)?;
            let mem_a = t.memory(actor, Hist::Current, track)?;
            let a = actor.head(&t.obs, None, mem_a.as_ref(), track)?;
            let q = q1n.head(&t.obs, Some(&a), mem_q.as_ref(), GradMode::Detached)?;
            let mut loss = q.mean_all()?.neg()?;
            // u in [-1, 1]: the penalty is scale-free across dimensions.
            if p.action_penalty > 0.0
                && let Some(u) = actor.unit_action(&a)?
            {
                let excess = if p.action_penalty_deadzone > 0.0 {
                    (u.abs()? - p.action_penalty_deadzone)?.relu()?
                } else {
                    // The plain penalty keeps its exact arithmetic (and so old runs' numbers).
                    u
                };
                loss = (loss + (excess.sqr()?.mean_all()? * p.action_penalty)?)?;
            }
            let v = loss.to_scalar::<f32>()?;
            if !v.is_finite() {
                return Err(Td3Error::NonFiniteLoss {
                    which: "actor",
                    update_index: idx,
                });
            }
            let grads = loss.backward()?;
            self.actor_opt.step(&grads)?;
            self.soft_update(p.polyak, "")?;
            actor_loss = Some(v);
        }
        self.updates += 1;
        Ok(UpdateStats {
            critic_loss,
            actor_loss,
            q_mean,
            update_index: idx,
        })
    }

    /// The Adam step sizes in use (the configured `actor_lr` and `critic_lr` unless
    /// [`Agent::set_learning_rates`] changed them).
    pub fn learning_rates(&self) -> LearningRates {
        LearningRates {
            actor: self.actor_opt.lr(),
            critic: self.critic_opt.lr(),
        }
    }

    /// Changes the Adam step sizes from the next update on, for a learning-rate schedule
    /// driven by the caller (who knows the training length). Adam's moments and step
    /// counts are kept, and checkpoints save the rates in use. Both must be finite and
    /// `> 0`; on an error nothing changes.
    pub fn set_learning_rates(&mut self, rates: LearningRates) -> Result<()> {
        crate::config::positive_finite("actor_lr", rates.actor)?;
        crate::config::positive_finite("critic_lr", rates.critic)?;
        self.actor_opt.set_lr(rates.actor);
        self.critic_opt.set_lr(rates.critic);
        Ok(())
    }

    /// Writes the whole agent: weights of the six networks and the Adam moments (one
    /// safetensors blob), plus configuration, counters and RNG state (JSON).
    pub fn save_checkpoint<W: Write>(&self, w: W) -> Result<()> {
        let mut entries = BTreeMap::new();
        for (name, v) in sorted_vars(&self.online, "") {
            entries.insert(name, var_entry(&v)?);
        }
        for (name, v) in sorted_vars(&self.target, "") {
            entries.insert(format!("{TARGET_PREFIX}{name}"), var_entry(&v)?);
        }
        for (tag, opt) in [("actor", &self.actor_opt), ("critic", &self.critic_opt)] {
            for (k, (name, v)) in opt.vars.iter().enumerate() {
                let dims = v.dims().to_vec();
                entries.insert(
                    format!("adam.{tag}.m.{name}"),
                    (dims.clone(), opt.m[k].clone()),
                );
                entries.insert(format!("adam.{tag}.v.{name}"), (dims, opt.v[k].clone()));
            }
        }
        let meta = CheckpointMeta {
            params: self.config.params().clone(),
            obs_dim: self.obs_dim,
            bounds: self.bounds.clone(),
            updates_done: self.updates,
            actor_adam_steps: self.actor_opt.step,
            critic_adam_steps: self.critic_opt.step,
            rng: RngState::of(&self.rng),
            learning_rates: Some(self.learning_rates()),
        };
        let meta = serde_json::to_vec(&meta).map_err(|e| corrupt(e.to_string()))?;
        write_framed(w, CKPT_MAGIC, &meta, &safetensors_bytes(&entries))
    }

    /// Restores an agent written by [`Agent::save_checkpoint`]; training continues exactly as
    /// if it had not been interrupted (given the same replay buffer).
    pub fn load_checkpoint<R: Read>(r: R) -> Result<Self> {
        let (meta, weights) = read_framed(r, CKPT_MAGIC)?;
        let meta: CheckpointMeta =
            serde_json::from_slice(&meta).map_err(|e| corrupt(format!("metadata: {e}")))?;
        let config = meta.params.check()?;
        let mut agent = Self::new(config, meta.obs_dim, meta.bounds)?;
        let mut map = load_safetensors(&weights)?;
        for (vm, prefix) in [(&agent.online, ""), (&agent.target, TARGET_PREFIX)] {
            for (name, v) in sorted_vars(vm, "") {
                v.set(&take_tensor(
                    &mut map,
                    &format!("{prefix}{name}"),
                    v.dims(),
                )?)?;
            }
        }
        for (tag, opt) in [
            ("actor", &mut agent.actor_opt),
            ("critic", &mut agent.critic_opt),
        ] {
            for k in 0..opt.vars.len() {
                let (name, v) = &opt.vars[k];
                let dims = v.dims().to_vec();
                let m = take_tensor(&mut map, &format!("adam.{tag}.m.{name}"), &dims)?;
                let vv = take_tensor(&mut map, &format!("adam.{tag}.v.{name}"), &dims)?;
                opt.m[k] = m.flatten_all()?.to_vec1::<f32>()?;
                opt.v[k] = vv.flatten_all()?.to_vec1::<f32>()?;
            }
        }
        no_extra(&map)?;
        agent.actor_opt.step = meta.actor_adam_steps;
        agent.critic_opt.step = meta.critic_adam_steps;
        agent.updates = meta.updates_done;
        agent.rng = meta.rng.restore()?;
        if let Some(rates) = meta.learning_rates {
            agent.set_learning_rates(rates)?;
        }
        Ok(agent)
    }

    /// Writes the actor's weights, the configuration and the bounds: everything
    /// [`Policy::load`] needs to act.
    pub fn export_policy<W: Write>(&self, w: W) -> Result<()> {
        let mut entries = BTreeMap::new();
        for (name, v) in sorted_vars(&self.online, "actor.") {
            entries.insert(name, var_entry(&v)?);
        }
        let meta = PolicyMeta {
            params: self.config.params().clone(),
            obs_dim: self.obs_dim,
            bounds: self.bounds.clone(),
        };
        let meta = serde_json::to_vec(&meta).map_err(|e| corrupt(e.to_string()))?;
        write_framed(w, POLICY_MAGIC, &meta, &safetensors_bytes(&entries))
    }

    /// Online (`target = false`) or target network variables as name -> tensor (detached
    /// copies), for inspection and tests.
    pub fn named_weights(&self, target: bool) -> Result<BTreeMap<String, Tensor>> {
        let vm = if target { &self.target } else { &self.online };
        sorted_vars(vm, "")
            .into_iter()
            .map(|(k, v)| Ok((k, v.as_detached_tensor().copy()?)))
            .collect()
    }
}

/// A deterministic policy loaded from [`Agent::export_policy`], for evaluation.
#[derive(Debug)]
pub struct Policy {
    config: Td3Config,
    obs_dim: usize,
    bounds: ActionBounds,
    actor: Net,
}

impl Policy {
    /// Reads an exported policy.
    pub fn load<R: Read>(r: R) -> Result<Self> {
        let (meta, weights) = read_framed(r, POLICY_MAGIC)?;
        let meta: PolicyMeta =
            serde_json::from_slice(&meta).map_err(|e| corrupt(format!("metadata: {e}")))?;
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
        let mut map = load_safetensors(&weights)?;
        for (name, v) in sorted_vars(&vm, "") {
            v.set(&take_tensor(&mut map, &name, v.dims())?)?;
        }
        no_extra(&map)?;
        Ok(Self {
            config,
            obs_dim: meta.obs_dim,
            bounds: meta.bounds,
            actor,
        })
    }
    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.bounds.dim()
    }
    /// The configuration the policy was trained with.
    pub fn config(&self) -> &Td3Config {
        &self.config
    }
    /// The action bounds.
    pub fn bounds(&self) -> &ActionBounds {
        &self.bounds
    }
    /// A fresh acting window sized for this policy.
    pub fn new_history(&self) -> History {
        History::new(self.obs_dim, self.act_dim(), self.config.history_len())
    }
    /// The deterministic action `mu(obs, history)`.
    pub fn act(&self, obs: &[f32], history: &History) -> Result<Vec<f32>> {
        let mut v = self.act_batch(&[obs], &[history])?;
        // One input row gives one output row.
        Ok(v.pop().expect("one action"))
    }
    /// Deterministic actions for many (observation, history) pairs.
    pub fn act_batch(&self, obs: &[&[f32]], histories: &[&History]) -> Result<Vec<Vec<f32>>> {
        let l = self.config.history_len();
        policy_actions(&self.actor, l, self.obs_dim, self.act_dim(), obs, histories)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::buffer::Transition;
    use crate::config::EncoderKind;

    fn small_params(l: usize) -> Td3Params {
        Td3Params {
            history_len: l,
            hidden: 8,
            mem_pre_layers: vec![8],
            mem_after_layers: vec![6],
            cur_layers: vec![8, 8],
            comb_layers: vec![8],
            batch_size: 16,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            seed: 5,
            ..Td3Params::default()
        }
    }

    fn agent(p: &Td3Params) -> Agent {
        let b = ActionBounds::new(vec![-1.0, 0.0], vec![1.0, 3.0]).unwrap();
        Agent::new(p.check().unwrap(), 3, b).unwrap()
    }

    fn buffer(n: usize, reward_scale: f32) -> ReplayBuffer {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut buf = ReplayBuffer::new(3, 2, 1000).unwrap();
        let mut o: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
        for i in 0..n {
            let next: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
            buf.push(&Transition {
                obs: &o,
                action: &[rng.random_range(-1.0..1.0), rng.random_range(0.0..3.0)],
                reward: reward_scale * rng.random_range(-1.0f32..1.0),
                next_obs: &next,
                terminated: i % 7 == 6,
                truncated: i % 11 == 10,
            })
            .unwrap();
            o = next;
        }
        buf
    }

    fn weights_equal(a: &BTreeMap<String, Tensor>, b: &BTreeMap<String, Tensor>) -> bool {
        a.len() == b.len()
            && a.iter().zip(b).all(|((ka, ta), (kb, tb))| {
                ka == kb
                    && ta.flatten_all().unwrap().to_vec1::<f32>().unwrap()
                        == tb.flatten_all().unwrap().to_vec1::<f32>().unwrap()
            })
    }

    #[test]
    fn variable_names_follow_pytorch_conventions() {
        let a = agent(&small_params(4));
        let w = a.named_weights(false).unwrap();
        for name in [
            "actor.mem_pre.0.weight",
            "actor.lstm.weight_ih_l0",
            "actor.lstm.weight_hh_l0",
            "actor.lstm.bias_ih_l0",
            "actor.lstm.bias_hh_l0",
            "actor.mem_after.0.weight",
            "actor.cur.1.bias",
            "actor.comb.0.weight",
            "actor.out.weight",
            "critic1.cur.0.weight",
            "critic2.out.bias",
        ] {
            assert!(w.contains_key(name), "{name} missing");
        }
        assert_eq!(w["actor.lstm.weight_hh_l0"].dims(), &[32, 8]);
        // The size estimate used to refuse huge networks is exact.
        let count = |prefix: &str| -> u128 {
            w.iter()
                .filter(|(k, _)| k.starts_with(prefix))
                .map(|(_, t)| t.elem_count() as u128)
                .sum()
        };
        let p = small_params(4);
        assert_eq!(count("actor."), param_count(&p, 3, 2, Role::Actor));
        assert_eq!(count("critic1."), param_count(&p, 3, 2, Role::Critic));
        let mp = Td3Params {
            encoder: EncoderKind::Mlp,
            ..small_params(4)
        };
        let mw = agent(&mp).named_weights(false).unwrap();
        let mcount: u128 = mw
            .iter()
            .filter(|(k, _)| k.starts_with("critic2."))
            .map(|(_, t)| t.elem_count() as u128)
            .sum();
        assert_eq!(mcount, param_count(&mp, 3, 2, Role::Critic));
        let huge = Td3Params {
            hidden: 1 << 16,
            ..small_params(4)
        };
        assert!(matches!(
            Agent::new(
                huge.check().unwrap(),
                3,
                ActionBounds::uniform(1, -1.0, 1.0).unwrap()
            ),
            Err(Td3Error::InvalidParameter {
                field: "hidden",
                ..
            })
        ));
        assert_eq!(w["critic1.cur.0.weight"].dims(), &[8, 5]);
        let mlp = agent(&Td3Params {
            encoder: EncoderKind::Mlp,
            ..small_params(4)
        });
        assert_eq!(
            mlp.named_weights(false).unwrap()["actor.mlp_enc.weight"].dims(),
            &[8, 32]
        );
        let plain = agent(&small_params(0));
        assert!(
            !plain
                .named_weights(false)
                .unwrap()
                .keys()
                .any(|k| k.contains("mem"))
        );
    }

    /// Statistics of the rescaled actions `u = (a - mid) / half` of the deterministic policy
    /// on fixed observations with an empty history.
    struct ActionStats {
        /// Mean of `u^2` over all action components.
        mean_u2: f32,
        /// Largest `|u|`.
        max_abs_u: f32,
    }

    fn action_stats(a: &mut Agent) -> ActionStats {
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let h = a.new_history();
        let (mid, half) = ([0.0f32, 1.5], [1.0f32, 1.5]);
        let (mut sum, mut max) = (0.0f32, 0.0f32);
        for _ in 0..20 {
            let o: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let act = a.act(&o, &h, false).unwrap();
            for k in 0..2 {
                let u = (act[k] - mid[k]) / half[k];
                sum += u * u;
                max = max.max(u.abs());
            }
        }
        ActionStats {
            mean_u2: sum / 40.0,
            max_abs_u: max,
        }
    }

    #[test]
    fn action_penalty_pulls_the_policy_to_the_centre_of_the_box() {
        // Rewards are independent of the action, so the critic gives no consistent direction:
        // with the penalty the actor's actions shrink towards the centre, without it they do not.
        let run = |c: f64| {
            let p = Td3Params {
                action_penalty: c,
                actor_lr: 1e-2,
                ..small_params(2)
            };
            let mut a = agent(&p);
            let start = action_stats(&mut a).mean_u2;
            let buf = buffer(60, 1.0);
            for _ in 0..60 {
                a.update(&buf).unwrap();
            }
            (start, action_stats(&mut a).mean_u2)
        };
        let (start, plain) = run(0.0);
        let (start_p, penalised) = run(10.0);
        assert_eq!(start, start_p, "same seed, same initial policy");
        assert!(
            penalised < 0.1 * start.max(plain),
            "start {start}, plain {plain}, penalised {penalised}"
        );
        assert!(matches!(
            Td3Params {
                action_penalty: -1.0,
                ..Td3Params::default()
            }
            .check(),
            Err(Td3Error::InvalidParameter {
                field: "action_penalty",
                ..
            })
        ));
    }

    #[test]
    fn a_penalty_dead_zone_pushes_back_only_the_actions_beyond_it() {
        // As above, the critic gives no consistent direction. With a dead zone of 0.1 the
        // penalty pushes the actions beyond it back but, unlike the plain penalty, does not
        // pull the policy on to the centre.
        let run = |deadzone: f64| {
            let p = Td3Params {
                action_penalty: 10.0,
                action_penalty_deadzone: deadzone,
                actor_lr: 1e-2,
                ..small_params(2)
            };
            let mut a = agent(&p);
            let start = action_stats(&mut a);
            let buf = buffer(60, 1.0);
            for _ in 0..60 {
                a.update(&buf).unwrap();
            }
            (start, action_stats(&mut a))
        };
        let (start, plain) = run(0.0);
        let (_, dead) = run(0.1);
        let (start_u2, start_max) = (start.mean_u2, start.max_abs_u);
        let (plain_u2, dead_u2, dead_max) = (plain.mean_u2, dead.mean_u2, dead.max_abs_u);
        // Measured: start max |u| 0.184, after 0.126 with the dead zone; mean u^2 0.0056
        // with it, 0.0002 without.
        assert!(
            start_max > 0.15,
            "the initial policy reaches past the dead zone: {start_max}"
        );
        assert!(
            dead_max < 0.8 * start_max,
            "actions pushed back towards the dead zone: {start_max} -> {dead_max}"
        );
        assert!(
            dead_u2 > 10.0 * plain_u2,
            "start {start_u2}, plain {plain_u2}, dead zone {dead_u2}"
        );
        for bad in [-0.1, 1.0, f64::NAN] {
            assert!(matches!(
                Td3Params {
                    action_penalty_deadzone: bad,
                    ..Td3Params::default()
                }
                .check(),
                Err(Td3Error::InvalidParameter {
                    field: "action_penalty_deadzone",
                    ..
                })
            ));
        }
    }

    #[test]
    fn a_small_actor_output_init_starts_the_policy_at_the_centre() {
        let p = small_params(3);
        let small = Td3Params {
            actor_out_init: 3e-3,
            ..p.clone()
        };
        let (mut a, mut b) = (agent(&p), agent(&small));
        // Only the actor's output layer differs: the draws are the same in number.
        let (wa, wb) = (
            a.named_weights(false).unwrap(),
            b.named_weights(false).unwrap(),
        );
        for (k, t) in &wa {
            let same = weights_equal(
                &BTreeMap::from([(k.clone(), t.clone())]),
                &BTreeMap::from([(k.clone(), wb[k].clone())]),
            );
            assert_eq!(same, !k.starts_with("actor.out."), "{k}");
        }
        let out = &wb["actor.out.weight"];
        assert!(max_diff(out, &out.zeros_like().unwrap()) <= 3e-3);
        // Bounds [-1, 1] x [0, 3]: centre (0, 1.5), half-widths (1, 1.5).
        let h = a.new_history();
        let mut spread = [0.0f32; 2];
        for k in 0..20 {
            let o = [0.1 * k as f32 - 1.0, 0.5, -0.3];
            let (da, db) = (a.act(&o, &h, false).unwrap(), b.act(&o, &h, false).unwrap());
            assert!(
                (db[0] - 0.0).abs() < 0.02 && (db[1] - 1.5).abs() < 0.03,
                "{db:?}"
            );
            spread[0] = spread[0].max(da[0].abs());
            spread[1] = spread[1].max((da[1] - 1.5).abs());
        }
        // The default initialisation is not that close to the centre (so the test can fail).
        assert!(spread[0] > 0.02 || spread[1] > 0.03, "{spread:?}");
        assert!(
            Td3Params {
                actor_out_init: -1.0,
                ..p
            }
            .check()
            .is_err()
        );
    }

    #[test]
    fn targets_start_as_copies_and_follow_polyak() {
        let p = small_params(3);
        let mut a = agent(&p);
        assert!(weights_equal(
            &a.named_weights(false).unwrap(),
            &a.named_weights(true).unwrap()
        ));
        let buf = buffer(50, 1.0);
        // Update 0 includes the actor step and the Polyak step on all targets.
        let before = a.named_weights(true).unwrap();
        let s = a.update(&buf).unwrap();
        assert!(s.actor_loss.is_some());
        let online = a.named_weights(false).unwrap();
        let after = a.named_weights(true).unwrap();
        let rho = p.polyak as f32;
        let mut moved = 0;
        for (k, t1) in &after {
            let t0 = before[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let on = online[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for (i, x) in t1
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .iter()
                .enumerate()
            {
                let e = rho * t0[i] + (1.0 - rho) * on[i];
                assert!((x - e).abs() <= 1e-6 * (1.0 + e.abs()), "{k}[{i}]");
                moved += usize::from(*x != t0[i]);
            }
        }
        assert!(moved > 0);
        // Update 1 is critic-only: targets do not move.
        let s = a.update(&buf).unwrap();
        assert!(s.actor_loss.is_none());
        assert_eq!(s.update_index, 1);
        assert!(weights_equal(&after, &a.named_weights(true).unwrap()));
        assert!(!weights_equal(&online, &a.named_weights(false).unwrap()));
    }

    #[test]
    fn backup_and_smoothing_hand_computed() {
        let t = |v: &[f32]| Tensor::from_slice(v, v.len(), &Device::Cpu).unwrap();
        let y = clipped_double_q_backup(
            &t(&[1.0, 2.0, -1.0]),
            &t(&[0.0, 1.0, 0.0]),
            &t(&[3.0, 5.0, -2.0]),
            &t(&[4.0, 1.0, -3.0]),
            0.5,
        )
        .unwrap();
        assert_eq!(y.to_vec1::<f32>().unwrap(), vec![2.5, 2.0, -2.5]);
        let m = |v: &[f32]| Tensor::from_slice(v, (2, 2), &Device::Cpu).unwrap();
        let low = Tensor::from_slice(&[-1.0f32, 0.0], (1, 2), &Device::Cpu).unwrap();
        let high = Tensor::from_slice(&[1.0f32, 3.0], (1, 2), &Device::Cpu).unwrap();
        let a = smooth_action(
            &m(&[0.9, 1.0, 0.0, 2.9]),
            &m(&[0.3, -2.0, -0.1, 0.05]),
            0.5,
            &low,
            &high,
        )
        .unwrap();
        let got = a.to_vec2::<f32>().unwrap();
        let want = [[1.0, 0.5], [-0.1, 2.95]];
        for r in 0..2 {
            for c in 0..2 {
                assert!((got[r][c] - want[r][c]).abs() < 1e-6, "{got:?}");
            }
        }
    }

    /// The target the update regresses on equals the formula evaluated sample by sample.
    #[test]
    fn td_target_matches_per_sample_evaluation() {
        let p = Td3Params {
            gamma: 0.7,
            ..small_params(3)
        };
        let a = agent(&p);
        let buf = buffer(40, 1.0);
        let batch = buf.gather(&[0, 6, 9, 10, 20], 3);
        let t = BatchTensors::new(&batch).unwrap();
        let noise = Tensor::zeros((5, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        let y = a
            .td_target(&t, &noise, None)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(batch.terminated, vec![0.0, 1.0, 0.0, 0.0, 1.0]);
        for k in 0..5 {
            let one = buf.gather(&[[0, 6, 9, 10, 20][k]], 3);
            let t1 = BatchTensors::new(&one).unwrap();
            let [ta, q1, q2] = &a.targets;
            let d = GradMode::Detached;
            let MemoryInput::Windows {
                next_hist,
                next_pack,
                ..
            } = &t1.mem
            else {
                panic!("a window batch");
            };
            let a2 = ta
                .forward(&t1.next_obs, None, next_hist, next_pack, d)
                .unwrap();
            let v1: f32 = q1
                .forward(&t1.next_obs, Some(&a2), next_hist, next_pack, d)
                .unwrap()
                .to_vec1()
                .unwrap()[0];
            let v2: f32 = q2
                .forward(&t1.next_obs, Some(&a2), next_hist, next_pack, d)
                .unwrap()
                .to_vec1()
                .unwrap()[0];
            let e = one.reward[0] + 0.7 * (1.0 - one.terminated[0]) * v1.min(v2);
            assert!((y[k] - e).abs() < 1e-5, "sample {k}: {} vs {e}", y[k]);
        }
    }

    /// Terminal transitions with reward `2 a_0`: once fitted, the critics' values and
    /// their finite-difference action gradient read back through `q_values` are those of
    /// `Q(h, o, a) = 2 a_0`.
    #[test]
    fn q_values_read_back_what_the_critics_learned() {
        let p = Td3Params {
            critic_lr: 1e-2,
            ..small_params(2)
        };
        let mut a = agent(&p);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut buf = ReplayBuffer::new(3, 2, 1000).unwrap();
        for _ in 0..400 {
            let o: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let act = [rng.random_range(-1.0f32..1.0), rng.random_range(0.0..3.0)];
            buf.push(&Transition {
                obs: &o,
                action: &act,
                reward: 2.0 * act[0],
                next_obs: &o,
                terminated: true,
                truncated: false,
            })
            .unwrap();
        }
        for _ in 0..1500 {
            a.update(&buf).unwrap();
        }
        let obs: &[f32] = &[0.3, -0.2, 0.5];
        let hist = a.new_history();
        let rows: Vec<[f32; 2]> = vec![[-0.5, 1.0], [0.0, 1.0], [0.5, 1.0], [0.55, 1.0]];
        let acts: Vec<&[f32]> = rows.iter().map(|r| r.as_slice()).collect();
        let q = a.q_values(&[obs; 4], &[&hist; 4], &acts).unwrap();
        for (r, v) in rows.iter().zip(&q) {
            for x in [v.q1, v.q2] {
                assert!((x - 2.0 * r[0] as f64).abs() < 0.15, "Q({r:?}) = {x}");
            }
        }
        let slope = (q[2].q1 - q[0].q1) / 1.0;
        assert!((slope - 2.0).abs() < 0.25, "dQ/da0 = {slope}");
        // One row alone gives what it gives in a batch.
        let one = a.q_values(&[obs], &[&hist], &[acts[3]]).unwrap();
        assert!((one[0].q1 - q[3].q1).abs() < 1e-6);
        // Mismatched lengths are typed errors.
        assert!(a.q_values(&[obs], &[&hist], &[&[0.0f32][..]]).is_err());
        assert!(a.q_values(&[obs; 2], &[&hist; 2], &[acts[0]]).is_err());
    }

    #[test]
    fn training_is_deterministic_and_resumes_exactly() {
        let p = small_params(3);
        let buf = buffer(60, 1.0);
        let mut a = agent(&p);
        let mut b = agent(&p);
        for _ in 0..3 {
            assert_eq!(
                a.update(&buf).unwrap().critic_loss,
                b.update(&buf).unwrap().critic_loss
            );
        }
        assert!(weights_equal(
            &a.named_weights(false).unwrap(),
            &b.named_weights(false).unwrap()
        ));
        let other = agent(&Td3Params {
            seed: 6,
            ..p.clone()
        });
        assert!(!weights_equal(
            &a.named_weights(false).unwrap(),
            &other.named_weights(false).unwrap()
        ));

        let mut ckpt = Vec::new();
        a.save_checkpoint(&mut ckpt).unwrap();
        let buf_bytes = buf.to_bytes();
        let h = a.new_history();
        let run = |ag: &mut Agent, bf: &ReplayBuffer| {
            let mut log = vec![];
            for _ in 0..4 {
                let s = ag.update(bf).unwrap();
                log.push((s.critic_loss, s.actor_loss, s.q_mean, s.update_index));
            }
            (
                log,
                ag.act(&[0.1, 0.2, 0.3], &h, true).unwrap(),
                ag.random_action(),
            )
        };
        let cont = run(&mut a, &buf);
        let mut resumed = Agent::load_checkpoint(ckpt.as_slice()).unwrap();
        assert_eq!(resumed.updates_done(), 3);
        let rbuf = ReplayBuffer::from_bytes(&buf_bytes).unwrap();
        let res = run(&mut resumed, &rbuf);
        assert_eq!(cont, res);
        assert!(weights_equal(
            &a.named_weights(false).unwrap(),
            &resumed.named_weights(false).unwrap()
        ));
        assert!(weights_equal(
            &a.named_weights(true).unwrap(),
            &resumed.named_weights(true).unwrap()
        ));
    }

    #[test]
    fn learning_rates_change_the_step_and_survive_checkpoints() {
        let p = small_params(3);
        let buf = buffer(60, 1.0);
        let start = agent(&p).named_weights(false).unwrap();
        // Adam's first step moves every weight with a gradient by about lr (m/sqrt(v) = +-1),
        // so the largest change after one update is the actor's or critics' step size.
        let max_change = |rates: Option<LearningRates>| {
            let mut a = agent(&p);
            if let Some(r) = rates {
                a.set_learning_rates(r).unwrap();
            }
            a.update(&buf).unwrap();
            let after = a.named_weights(false).unwrap();
            let mut m = 0.0f32;
            for (k, t) in &after {
                m = m.max(max_diff(t, &start[k]));
            }
            m
        };
        let default = max_change(None);
        let small = max_change(Some(LearningRates {
            actor: 1e-5,
            critic: 1e-5,
        }));
        assert!((default - 1e-3).abs() < 2e-4, "{default}");
        assert!((small - 1e-5).abs() < 2e-6, "{small}");

        let mut a = agent(&p);
        let configured = a.learning_rates();
        assert_eq!(
            configured,
            LearningRates {
                actor: 1e-3,
                critic: 1e-3
            }
        );
        for bad in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
            let e = a.set_learning_rates(LearningRates {
                actor: 1e-4,
                critic: bad,
            });
            assert!(matches!(
                e,
                Err(Td3Error::InvalidParameter {
                    field: "critic_lr",
                    ..
                })
            ));
            assert_eq!(
                a.learning_rates(),
                configured,
                "a rejected call changes nothing"
            );
        }
        let rates = LearningRates {
            actor: 2e-4,
            critic: 5e-4,
        };
        a.set_learning_rates(rates).unwrap();
        let mut ckpt = Vec::new();
        a.save_checkpoint(&mut ckpt).unwrap();
        let resumed = Agent::load_checkpoint(ckpt.as_slice()).unwrap();
        assert_eq!(resumed.learning_rates(), rates);
    }

    #[test]
    fn policy_export_acts_like_the_agent() {
        let mut a = agent(&small_params(3));
        let buf = buffer(30, 1.0);
        a.update(&buf).unwrap();
        let mut bytes = Vec::new();
        a.export_policy(&mut bytes).unwrap();
        let pol = Policy::load(bytes.as_slice()).unwrap();
        let mut h1 = pol.new_history();
        let h0 = pol.new_history();
        h1.push(&[0.5, -0.5, 0.1], &[0.2, 1.0]).unwrap();
        let obs: [&[f32]; 2] = [&[0.1, 0.2, 0.3], &[-1.0, 0.0, 1.0]];
        let want = a.act_batch(&obs, &[&h0, &h1]).unwrap();
        assert_eq!(pol.act_batch(&obs, &[&h0, &h1]).unwrap(), want);
        assert_eq!(pol.act(obs[1], &h1).unwrap(), want[1]);
        assert_eq!(a.act(obs[1], &h1, false).unwrap(), want[1]);
        for act in &want {
            assert!((-1.0..=1.0).contains(&act[0]) && (0.0..=3.0).contains(&act[1]));
        }
        // The history changes the action: the memory branch is live.
        assert_ne!(a.act_batch(&[obs[1]], &[&h0]).unwrap()[0], want[1]);
        assert!(matches!(
            Agent::load_checkpoint(bytes.as_slice()),
            Err(Td3Error::Corrupt { .. })
        ));
    }

    #[test]
    fn batches_whose_history_windows_cannot_fit_are_refused_at_construction() {
        let b = ActionBounds::new(vec![-1.0, 0.0], vec![1.0, 3.0]).unwrap();
        let mut p = small_params(1 << 16);
        p.batch_size = 1 << 16;
        let err = Agent::new(p.check().unwrap(), 3, b.clone()).unwrap_err();
        assert!(
            matches!(
                err,
                Td3Error::InvalidParameter {
                    field: "batch_size",
                    ..
                }
            ),
            "{err:?}"
        );
        // 2^28 / 5 entries per window row: a batch of 1024 windows of 20 is far inside.
        let mut p = small_params(20);
        p.batch_size = 1024;
        assert!(Agent::new(p.check().unwrap(), 3, b).is_ok());
    }

    #[test]
    fn a_policy_file_asking_for_absurd_sizes_is_refused_before_allocating() {
        let a = agent(&small_params(3));
        let mut bytes = Vec::new();
        a.export_policy(&mut bytes).unwrap();
        let (meta, weights) = read_framed(bytes.as_slice(), POLICY_MAGIC).unwrap();
        let meta: PolicyMeta = serde_json::from_slice(&meta).unwrap();
        // Each width passes Td3Params::check (<= 65536); together 3.6e9 parameters.
        let mut huge_layers = meta.params.clone();
        huge_layers.cur_layers = vec![60_000, 60_000];
        assert!(huge_layers.check().is_ok());
        for (obs_dim, params) in [
            (0, meta.params.clone()),
            (1 << 40, meta.params.clone()),
            (meta.obs_dim, huge_layers),
        ] {
            let bad = PolicyMeta {
                params,
                obs_dim,
                bounds: meta.bounds.clone(),
            };
            let mut file = Vec::new();
            write_framed(
                &mut file,
                POLICY_MAGIC,
                &serde_json::to_vec(&bad).unwrap(),
                &weights,
            )
            .unwrap();
            assert!(
                matches!(
                    Policy::load(file.as_slice()),
                    Err(Td3Error::InvalidParameter { .. })
                ),
                "obs_dim {obs_dim}"
            );
        }
    }

    #[test]
    fn random_and_exploring_actions_stay_in_bounds() {
        let mut a = agent(&Td3Params {
            act_noise: 5.0,
            ..small_params(2)
        });
        let h = a.new_history();
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..200 {
            for act in [
                a.random_action(),
                a.act(&[0.3, 0.1, -0.2], &h, true).unwrap(),
            ] {
                assert!(
                    (-1.0..=1.0).contains(&act[0]) && (0.0..=3.0).contains(&act[1]),
                    "{act:?}"
                );
                seen.insert(act[0].to_bits());
            }
        }
        // Noise that large must hit both clip limits and many values in between.
        assert!(seen.contains(&(-1.0f32).to_bits()) && seen.contains(&1.0f32.to_bits()));
        assert!(seen.len() > 100);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let mut a = agent(&small_params(2));
        let h = a.new_history();
        assert!(matches!(
            a.act(&[0.0; 2], &h, false),
            Err(Td3Error::DimensionMismatch { .. })
        ));
        assert!(matches!(
            a.act(&[0.0, f32::NAN, 0.0], &h, false),
            Err(Td3Error::NonFinite { .. })
        ));
        let wrong_h = History::new(3, 1, 2);
        assert!(matches!(
            a.act(&[0.0; 3], &wrong_h, false),
            Err(Td3Error::DimensionMismatch { .. })
        ));
        assert!(matches!(
            a.act_batch(&[&[0.0; 3]], &[]),
            Err(Td3Error::DimensionMismatch { .. })
        ));
        assert!(matches!(
            a.update(&ReplayBuffer::new(3, 2, 5).unwrap()),
            Err(Td3Error::EmptyBuffer)
        ));
        assert!(matches!(
            a.update(&ReplayBuffer::new(2, 2, 5).unwrap()),
            Err(Td3Error::DimensionMismatch { .. })
        ));
        // Finite but enormous rewards overflow the squared error.
        let huge = buffer(20, 3e38);
        a.update(&buffer(20, 1.0)).unwrap();
        match a.update(&huge) {
            Err(Td3Error::NonFiniteLoss {
                which: "critic",
                update_index,
            }) => assert_eq!(update_index, 1),
            other => panic!("expected a non-finite loss, got {other:?}"),
        }
        assert!(
            Agent::new(
                small_params(2).check().unwrap(),
                0,
                ActionBounds::uniform(1, -1.0, 1.0).unwrap()
            )
            .is_err()
        );
    }

    #[test]
    fn corrupt_or_mismatched_checkpoints_are_rejected() {
        let a = agent(&small_params(2));
        let mut bytes = Vec::new();
        a.save_checkpoint(&mut bytes).unwrap();
        assert!(Agent::load_checkpoint(bytes.as_slice()).is_ok());
        for cut in [0, 7, 20, bytes.len() / 2, bytes.len() - 1] {
            assert!(
                matches!(
                    Agent::load_checkpoint(&bytes[..cut]),
                    Err(Td3Error::Corrupt { .. })
                ),
                "cut {cut}"
            );
        }
        let mut bad = bytes.clone();
        bad[0] ^= 1;
        assert!(matches!(
            Agent::load_checkpoint(bad.as_slice()),
            Err(Td3Error::Corrupt { .. })
        ));
        // Metadata of one agent with the weights of a differently sized one.
        let other = agent(&Td3Params {
            hidden: 4,
            ..small_params(2)
        });
        let mut ob = Vec::new();
        other.save_checkpoint(&mut ob).unwrap();
        let (meta, _) = read_framed(bytes.as_slice(), CKPT_MAGIC).unwrap();
        let (_, weights) = read_framed(ob.as_slice(), CKPT_MAGIC).unwrap();
        let mut mixed = Vec::new();
        write_framed(&mut mixed, CKPT_MAGIC, &meta, &weights).unwrap();
        assert!(matches!(
            Agent::load_checkpoint(mixed.as_slice()),
            Err(Td3Error::Mismatch { .. })
        ));
        // Garbage inside the safetensors blob.
        let mut junk = Vec::new();
        write_framed(&mut junk, CKPT_MAGIC, &meta, b"not safetensors").unwrap();
        assert!(matches!(
            Agent::load_checkpoint(junk.as_slice()),
            Err(Td3Error::Corrupt { .. })
        ));
        // Corrupting any sampled byte gives an error or a loadable agent, never a panic.
        for k in 0..300 {
            let pos = (k * 7919) % bytes.len();
            let mut b = bytes.clone();
            b[pos] ^= 0x5a;
            let _ = Agent::load_checkpoint(b.as_slice());
        }
        // Bad JSON metadata.
        let mut js = Vec::new();
        write_framed(&mut js, CKPT_MAGIC, b"{", &weights).unwrap();
        assert!(matches!(
            Agent::load_checkpoint(js.as_slice()),
            Err(Td3Error::Corrupt { .. })
        ));
    }

    /// Episodes of lengths 5, 3, 4, 1, 5 (ends alternating between termination and
    /// truncation) and an open one of 2, in a buffer of 18: the first episode keeps only its
    /// last 3 transitions.
    fn episode_buffer() -> ReplayBuffer {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut buf = ReplayBuffer::new(3, 2, 18).unwrap();
        for (e, &len) in [5usize, 3, 4, 1, 5, 2].iter().enumerate() {
            let mut o: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
            for t in 0..len {
                let next: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
                let last = t + 1 == len && e < 5;
                buf.push(&Transition {
                    obs: &o,
                    action: &[rng.random_range(-1.0..1.0), rng.random_range(0.0..3.0)],
                    reward: rng.random_range(-1.0f32..1.0),
                    next_obs: &next,
                    terminated: last && e % 2 == 0,
                    truncated: last && e % 2 == 1,
                })
                .unwrap();
                o = next;
            }
        }
        assert_eq!((buf.len(), buf.num_episodes()), (18, 6));
        buf
    }

    #[test]
    fn n_step_targets_hand_computed() {
        // Two stored episodes: [r 1, 2, 3; terminal at the end] and [r 4, 5; open].
        let (r, d, v) = (
            [1.0, 2.0, 3.0, 4.0, 5.0],
            [0.0, 0.0, 1.0, 0.0, 0.0],
            [10.0, 20.0, 30.0, 40.0, 50.0],
        );
        let y = |n| n_step_targets(&r, &d, &v, &[3, 2], 0.5, n);
        // n = 1 is the one-step backup r + 0.5 (1 - d) v.
        assert_eq!(y(1), vec![6.0, 12.0, 3.0, 24.0, 30.0]);
        // n = 2: 1 + 0.5*2 + 0.25*20 = 7; 2 + 0.5*3 + 0 = 3.5; 3; 4 + 0.5*5 + 0.25*50 = 19;
        // 5 + 0.5*50 = 30 (one step left).
        assert_eq!(y(2), vec![7.0, 3.5, 3.0, 19.0, 30.0]);
        // n >= the episode: Monte-Carlo to the terminal state, bootstrap at the open end.
        assert_eq!(y(10), vec![2.75, 3.5, 3.0, 19.0, 30.0]);
    }

    #[test]
    fn n_step_updates_read_the_later_steps_of_each_episode() {
        let buf = episode_buffer();
        let batch = buf.gather_episodes(&[0, 1, 2, 3, 4, 5]);
        let segments = batch.episode_len.clone();
        assert_eq!(segments, vec![3, 3, 4, 1, 5, 2]);
        let t = BatchTensors::episodes(&batch, 5).unwrap();
        let noise = Tensor::zeros((18, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        let params = |n_step| Td3Params {
            gamma: 0.8,
            n_step,
            ..episodes_params(5)
        };
        let target = |n_step| {
            agent(&params(n_step))
                .td_target(&t, &noise, Some(&batch))
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        // The one-step targets give the bootstrap values v = (y - r) / gamma.
        let (r, d) = (&batch.transitions.reward, &batch.transitions.terminated);
        let y1 = target(1);
        let v: Vec<f32> = (0..18)
            .map(|k| {
                if d[k] == 0.0 {
                    (y1[k] - r[k]) / 0.8
                } else {
                    0.0
                }
            })
            .collect();
        let y3 = target(3);
        let expected = n_step_targets(r, d, &v, &segments, 0.8, 3);
        for k in 0..18 {
            assert!(
                (y3[k] - expected[k]).abs() < 1e-5,
                "{k}: {} vs {}",
                y3[k],
                expected[k]
            );
        }
        // The first stored episode ends in termination: its first target is the discounted
        // sum of its three rewards, with no bootstrap.
        let mc = r[0] + 0.8 * r[1] + 0.64 * r[2];
        assert_eq!(d[2], 1.0);
        assert!((y3[0] - mc).abs() < 1e-6, "{} vs {mc}", y3[0]);
        // Window batches have no later steps: n > 1 needs episode batching.
        let windows = Td3Params {
            n_step: 3,
            ..small_params(5)
        };
        assert!(matches!(
            windows.check(),
            Err(Td3Error::InvalidParameter {
                field: "n_step",
                ..
            })
        ));
        assert!(params(0).check().is_err());
    }

    fn episodes_params(l: usize) -> Td3Params {
        Td3Params {
            batching: Batching::Episodes,
            ..small_params(l)
        }
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    /// The same transitions as an episode batch and as a window batch (every stored episode,
    /// one of them twice, in shuffled order).
    fn both_batches(buf: &ReplayBuffer, l: usize) -> (EpisodeBatch, Batch) {
        let eps = [2, 0, 5, 1, 3, 4, 2];
        let eb = buf.gather_episodes(&eps);
        let wb = buf.gather(&buf.episode_transitions(&eps), l);
        assert_eq!(eb.episode_len, vec![4, 3, 2, 3, 1, 5, 4]);
        assert_eq!(eb.transitions.size, wb.size);
        (eb, wb)
    }

    /// One pass per episode gives, for every step, the encodings of `h_t` and `h_{t+1}` that
    /// the per-transition windows give, and the same gradients w.r.t. the memory weights.
    #[test]
    fn episode_pass_matches_windows_forward_and_gradients() {
        let l = 5;
        let a = agent(&episodes_params(l));
        let buf = episode_buffer();
        let (eb, wb) = both_batches(&buf, l);
        let te = BatchTensors::episodes(&eb, l).unwrap();
        let tw = BatchTensors::new(&wb).unwrap();
        for (x, y) in [
            (&te.obs, &tw.obs),
            (&te.action, &tw.action),
            (&te.reward, &tw.reward),
            (&te.next_obs, &tw.next_obs),
            (&te.terminated, &tw.terminated),
        ] {
            assert_eq!(max_diff(x, y), 0.0);
        }
        // Step 0 of each episode has an empty history, the rest do not.
        assert_eq!(wb.hist_len.iter().filter(|&&n| n == 0).count(), 7);
        assert_eq!(*wb.next_hist_len.iter().max().unwrap(), l);
        let n = wb.size;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (k, net) in a.nets.iter().enumerate() {
            let name = NET_NAMES[k];
            for which in [Hist::Current, Hist::Next] {
                let e = te.memory(net, which, GradMode::Detached).unwrap().unwrap();
                let w = tw.memory(net, which, GradMode::Detached).unwrap().unwrap();
                assert_eq!(e.dims(), &[n, 6]);
                let d = max_diff(&e, &w);
                assert!(d < 1e-5, "{name} {which:?}: encodings differ by {d}");
            }
            // A loss reading both encodings of every step.
            let p = Tensor::from_vec(
                (0..n * 6).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
                (n, 6),
                &Device::Cpu,
            )
            .unwrap();
            let q = p.sqr().unwrap().affine(1.0, -0.3).unwrap();
            let loss = |t: &BatchTensors| {
                let c = t
                    .memory(net, Hist::Current, GradMode::Track)
                    .unwrap()
                    .unwrap();
                let x = t.memory(net, Hist::Next, GradMode::Track).unwrap().unwrap();
                ((c * &p).unwrap().sum_all().unwrap() + (x * &q).unwrap().sum_all().unwrap())
                    .unwrap()
                    .backward()
                    .unwrap()
            };
            let (ge, gw) = (loss(&te), loss(&tw));
            let mut checked = 0;
            for (vname, v) in sorted_vars(&a.online, &format!("{name}.")) {
                if !["mem_pre", "lstm", "mem_after"]
                    .iter()
                    .any(|m| vname.contains(m))
                {
                    continue;
                }
                let (x, y) = (ge.get(v.as_tensor()), gw.get(v.as_tensor()));
                let d = max_diff(x.unwrap(), y.unwrap());
                assert!(d < 1e-5, "gradient of {vname} differs by {d}");
                checked += 1;
            }
            // mem_pre (2), the LSTM (4), mem_after (2).
            assert_eq!(checked, 8);
        }
    }

    /// A whole update (critic, actor, Polyak), then a critic-only one, on the same
    /// transitions gives the same weights whichever way the memory is batched.
    #[test]
    fn episode_update_matches_window_update() {
        let l = 5;
        let buf = episode_buffer();
        let (eb, wb) = both_batches(&buf, l);
        // A fast Polyak step, so that the targets move measurably too.
        let pw = Td3Params {
            polyak: 0.5,
            ..small_params(l)
        };
        let pe = Td3Params {
            batching: Batching::Episodes,
            ..pw.clone()
        };
        let mut by_windows = agent(&pw);
        let mut by_episodes = agent(&pe);
        for _ in 0..2 {
            let sw = by_windows.update_on_windows(&wb).unwrap();
            let se = by_episodes.update_on_episodes(&eb).unwrap();
            assert!((sw.critic_loss - se.critic_loss).abs() < 1e-5 * (1.0 + sw.critic_loss));
            assert!((sw.q_mean - se.q_mean).abs() < 1e-5);
            assert_eq!(sw.actor_loss.is_some(), se.actor_loss.is_some());
            if let (Some(x), Some(y)) = (sw.actor_loss, se.actor_loss) {
                assert!((x - y).abs() < 1e-5);
            }
        }
        let mut worst = 0.0f32;
        for target in [false, true] {
            let ww = by_windows.named_weights(target).unwrap();
            let we = by_episodes.named_weights(target).unwrap();
            assert_eq!(ww.len(), we.len());
            let before = agent(&pw).named_weights(target).unwrap();
            for (k, w) in &ww {
                let d = max_diff(w, &we[k]);
                worst = worst.max(d);
                assert!(d < 1e-5, "{k} (target {target}) differs by {d}");
            }
            // The updates did move the weights (well beyond the tolerance).
            let moved = ww
                .iter()
                .map(|(k, w)| max_diff(w, &before[k]))
                .fold(0.0f32, f32::max);
            assert!(moved > 1e-4, "target {target}: moved {moved}");
        }
        eprintln!("largest weight difference {worst}");
    }

    #[test]
    fn episode_batching_samples_episodes_and_resumes_exactly() {
        let p = Td3Params {
            batch_size: 10,
            ..episodes_params(5)
        };
        let buf = episode_buffer();
        let mut a = agent(&p);
        let mut b = agent(&p);
        for _ in 0..3 {
            let (x, y) = (a.update(&buf).unwrap(), b.update(&buf).unwrap());
            assert_eq!((x.critic_loss, x.actor_loss), (y.critic_loss, y.actor_loss));
        }
        assert!(weights_equal(
            &a.named_weights(false).unwrap(),
            &b.named_weights(false).unwrap()
        ));
        let mut ckpt = Vec::new();
        a.save_checkpoint(&mut ckpt).unwrap();
        let mut resumed = Agent::load_checkpoint(ckpt.as_slice()).unwrap();
        assert_eq!(resumed.config().batching(), Batching::Episodes);
        for _ in 0..3 {
            let (x, y) = (a.update(&buf).unwrap(), resumed.update(&buf).unwrap());
            assert_eq!((x.critic_loss, x.q_mean), (y.critic_loss, y.q_mean));
        }
        assert!(weights_equal(
            &a.named_weights(true).unwrap(),
            &resumed.named_weights(true).unwrap()
        ));
        // Windows and episodes draw different batches from the same stream.
        let mut w = agent(&Td3Params {
            batch_size: 10,
            ..small_params(5)
        });
        let mut e = agent(&p);
        assert_ne!(
            w.update(&buf).unwrap().critic_loss,
            e.update(&buf).unwrap().critic_loss
        );
    }

    #[test]
    fn episodes_longer_than_the_history_are_typed_errors() {
        let buf = episode_buffer();
        // The longest stored episode has 5 transitions.
        let mut a = agent(&episodes_params(4));
        let mut seen = false;
        for _ in 0..20 {
            match a.update(&buf) {
                Ok(_) => {}
                Err(Td3Error::EpisodeTooLong { len, history_len }) => {
                    assert_eq!((len, history_len), (5, 4));
                    seen = true;
                    break;
                }
                Err(other) => panic!("unexpected {other:?}"),
            }
        }
        assert!(seen);
        let c = episodes_params(4).check().unwrap();
        assert!(matches!(
            c.check_episode_len(5),
            Err(Td3Error::EpisodeTooLong {
                len: 5,
                history_len: 4
            })
        ));
        assert!(c.check_episode_len(4).is_ok());
        assert!(
            small_params(4)
                .check()
                .unwrap()
                .check_episode_len(500)
                .is_ok()
        );
        let (eb, _) = both_batches(&buf, 5);
        let mut bad = eb.clone();
        bad.episode_len[0] += 1;
        assert!(matches!(
            BatchTensors::episodes(&bad, 6),
            Err(Td3Error::DimensionMismatch { .. })
        ));
    }
}
