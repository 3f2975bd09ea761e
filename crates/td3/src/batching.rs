//! Batch building: replayed transitions and their histories as network inputs.

use candle_core::{Device, Tensor};

use crate::buffer::{Batch, EpisodeBatch, History};
use crate::error::{Result, Td3Error, check_finite, check_len};
use crate::nets::{EpisodeLayout, GradMode, Net, Packing};

/// The memory-branch inputs of a batch.
pub(crate) enum MemoryInput {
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
pub(crate) enum Hist {
    /// `h_t`, for the online networks.
    Current,
    /// `h_{t+1}`, for the TD target.
    Next,
}

/// Batch arrays as tensors.
pub(crate) struct BatchTensors {
    pub(crate) size: usize,
    pub(crate) obs: Tensor,
    pub(crate) action: Tensor,
    pub(crate) reward: Tensor,
    pub(crate) next_obs: Tensor,
    pub(crate) terminated: Tensor,
    pub(crate) mem: MemoryInput,
}

impl BatchTensors {
    /// The transition part of `b` with the given memory inputs.
    pub(crate) fn with_memory(b: &Batch, mem: MemoryInput) -> Result<Self> {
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
    pub(crate) fn new(b: &Batch) -> Result<Self> {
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
    pub(crate) fn episodes(eb: &EpisodeBatch, l: usize) -> Result<Self> {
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
    pub(crate) fn memory(&self, net: &Net, which: Hist, mode: GradMode) -> Result<Option<Tensor>> {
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
pub(crate) fn policy_actions(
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
pub(crate) struct Rows {
    obs: Tensor,
    act: Option<Tensor>,
    hist: Tensor,
    pack: Packing,
}

impl Rows {
    pub(crate) fn forward(&self, net: &Net) -> Result<Tensor> {
        net.forward(
            &self.obs,
            self.act.as_ref(),
            &self.hist,
            &self.pack,
            GradMode::Detached,
        )
    }

    pub(crate) fn pack(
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
