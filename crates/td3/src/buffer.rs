//! Episode-aware replay storage ([`ReplayBuffer`]), sampled mini-batches ([`Batch`]) and the
//! rolling acting window ([`History`]).
//!
//! Transitions are stored once each, in push order, in flat ring arrays; episodes are kept as
//! `(start, len, terminal)` records beside them, so a history window is cut exactly at its
//! episode's first *stored* transition and never leaks into the previous episode, whether that
//! one ended by termination or by truncation (a time limit).

use std::collections::VecDeque;

use rand::Rng;

use crate::error::{Result, Td3Error, check_finite, check_len, corrupt};
use rl_core::{TensorData, Tensors};

/// One environment step, borrowed from the caller (`rl-core`'s).
pub use rl_core::Transition;

/// The rolling window of the current episode's last `max_len` (observation, action) pairs,
/// used when acting: push `(o_t, a_t)` after choosing `a_t`, [`History::clear`] at each reset.
#[derive(Clone, Debug)]
pub struct History {
    obs_dim: usize,
    act_dim: usize,
    max_len: usize,
    pairs: VecDeque<f32>,
}

impl History {
    /// An empty window for pairs of the given sizes, keeping at most `max_len` pairs.
    pub fn new(obs_dim: usize, act_dim: usize, max_len: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            max_len,
            // Grows on demand: a huge `max_len` must not become a huge (or overflowing)
            // up-front allocation.
            pairs: VecDeque::new(),
        }
    }
    /// Appends the pair `(obs, action)`, dropping the oldest pair when full.
    pub fn push(&mut self, obs: &[f32], action: &[f32]) -> Result<()> {
        check_len("history observation", self.obs_dim, obs.len())?;
        check_len("history action", self.act_dim, action.len())?;
        check_finite("history observation", obs)?;
        check_finite("history action", action)?;
        if self.max_len == 0 {
            return Ok(());
        }
        if self.len() == self.max_len {
            self.pairs.drain(..self.obs_dim + self.act_dim);
        }
        self.pairs.extend(obs);
        self.pairs.extend(action);
        Ok(())
    }
    /// Forgets every pair (call at episode start).
    pub fn clear(&mut self) {
        self.pairs.clear();
    }
    /// Number of stored pairs.
    pub fn len(&self) -> usize {
        self.pairs.len() / (self.obs_dim + self.act_dim).max(1)
    }
    /// `true` when no pair is stored.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }
    /// Observation size of each pair.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action size of each pair.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Writes the last `min(len, l)` pairs, oldest first, into `out[.. l * pair]` (left
    /// aligned, the rest zero) and returns how many were written.
    pub(crate) fn write_window(&self, l: usize, out: &mut [f32]) -> usize {
        let d = self.obs_dim + self.act_dim;
        let n = self.len().min(l);
        let skip = (self.len() - n) * d;
        out.fill(0.0);
        for (o, v) in out.iter_mut().zip(self.pairs.iter().skip(skip)) {
            *o = *v;
        }
        n
    }
}

/// A mini-batch with histories, as flat row-major arrays (`B` = [`Batch::size`],
/// `l` = [`Batch::history_len`], `D = obs_dim + act_dim`).
///
/// `hist` row `b` holds `h_t`: the last `hist_len[b] <= l` pairs `(o, a)` *before* `t` in the
/// same episode, oldest first, zero padded at the end. `next_hist` holds `h_{t+1}`, which ends
/// with `(o_t, a_t)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// Number of samples `B`.
    pub size: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Window length `l` of `hist` and `next_hist`.
    pub history_len: usize,
    /// `[B, obs_dim]` observations `o_t`.
    pub obs: Vec<f32>,
    /// `[B, act_dim]` actions `a_t`.
    pub action: Vec<f32>,
    /// `[B]` rewards.
    pub reward: Vec<f32>,
    /// `[B, obs_dim]` next observations `o_{t+1}`.
    pub next_obs: Vec<f32>,
    /// `[B]` 1.0 where `o_{t+1}` is terminal, else 0.0 (truncation is not terminal).
    pub terminated: Vec<f32>,
    /// `[B, l, D]` histories `h_t`.
    pub hist: Vec<f32>,
    /// `[B]` valid pairs in each `hist` row.
    pub hist_len: Vec<usize>,
    /// `[B, l, D]` histories `h_{t+1}`.
    pub next_hist: Vec<f32>,
    /// `[B]` valid pairs in each `next_hist` row.
    pub next_hist_len: Vec<usize>,
}

/// A mini-batch of whole episodes ([`ReplayBuffer::sample_episodes`]), for
/// [`crate::Batching::Episodes`].
///
/// `transitions` holds every stored step of the sampled episodes, episode after episode, each
/// in time order; it carries no windows (`history_len = 0`, `hist` and `next_hist` empty,
/// lengths zero): the histories are the episode's own earlier rows. Episode `e` is rows
/// `episode_len[..e].sum() ..` of it.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeBatch {
    /// The transitions, `transitions.size = episode_len.iter().sum()`.
    pub transitions: Batch,
    /// `[E]` stored transitions of each sampled episode (each `>= 1`).
    pub episode_len: Vec<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Episode {
    /// Global index of the first stored transition.
    start: u64,
    /// Stored transitions.
    len: u32,
    /// The last transition was terminal.
    terminal: bool,
    /// Still accepting transitions.
    open: bool,
}

/// FIFO replay memory of whole episodes, sampling transitions with their histories.
///
/// Memory per transition is `4 (obs_dim + act_dim + 1)` bytes plus, per episode, one final
/// observation and a 16-byte record: `next_obs` is not stored, it is the next transition's
/// observation or the episode's final one. Transitions of one episode must be pushed
/// consecutively; an episode ends at `terminated || truncated` or [`ReplayBuffer::end_episode`].
/// When full, the oldest transition is evicted; a window then starts at the oldest retained
/// transition of its episode.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    /// Global index of the oldest stored transition; slot = global % capacity.
    head: u64,
    len: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    episodes: VecDeque<Episode>,
    /// `obs_dim` floats per entry of `episodes`: `o_{t+1}` of its last transition.
    final_obs: VecDeque<f32>,
}

/// Sizes and FIFO position of a stored buffer ([`ReplayBuffer::to_tensors`]).
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct BufferMeta {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    head: u64,
    len: usize,
}

/// An empty vector with exactly `n` reserved floats, or a typed error if that is impossible.
fn reserve(n: Option<usize>) -> Result<Vec<f32>> {
    let too_big = || Td3Error::InvalidParameter {
        field: "buffer_capacity",
        value: format!("{n:?} floats"),
        expected: "a capacity that fits in memory",
    };
    let n = n.ok_or_else(too_big)?;
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| too_big())?;
    Ok(v)
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` transitions. Storage is reserved up front
    /// (untouched pages cost no resident memory on common operating systems).
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Result<Self> {
        let bad = |field, value: usize| Td3Error::InvalidParameter {
            field,
            value: value.to_string(),
            expected: "> 0",
        };
        if obs_dim == 0 {
            return Err(bad("obs_dim", obs_dim));
        }
        if act_dim == 0 {
            return Err(bad("act_dim", act_dim));
        }
        if capacity == 0 {
            return Err(bad("buffer_capacity", capacity));
        }
        Ok(Self {
            obs_dim,
            act_dim,
            capacity,
            head: 0,
            len: 0,
            obs: reserve(capacity.checked_mul(obs_dim))?,
            act: reserve(capacity.checked_mul(act_dim))?,
            rew: reserve(Some(capacity))?,
            episodes: VecDeque::new(),
            final_obs: VecDeque::new(),
        })
    }

    /// An empty buffer of the same sizes that reserves nothing: a stand-in while the real
    /// one is lent out.
    pub(crate) fn empty_like(other: &Self) -> Self {
        Self {
            obs_dim: other.obs_dim,
            act_dim: other.act_dim,
            capacity: other.capacity,
            head: 0,
            len: 0,
            obs: Vec::new(),
            act: Vec::new(),
            rew: Vec::new(),
            episodes: VecDeque::new(),
            final_obs: VecDeque::new(),
        }
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }
    /// `true` when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Maximum stored transitions.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Episodes with at least one stored transition.
    pub fn num_episodes(&self) -> usize {
        self.episodes.iter().filter(|e| e.len > 0).count()
    }

    /// Heap bytes reserved by the buffer's storage.
    pub fn memory_bytes(&self) -> usize {
        4 * (self.obs.capacity() + self.act.capacity() + self.rew.capacity())
            + 4 * self.final_obs.capacity()
            + std::mem::size_of::<Episode>() * self.episodes.capacity()
    }
    /// Raw bytes of one transition's `(obs, action, reward, terminated, truncated)`.
    pub fn raw_transition_bytes(&self) -> usize {
        4 * (self.obs_dim + self.act_dim + 1) + 2
    }

    /// Closes the open episode, if any, as if its last transition had been truncated.
    pub fn end_episode(&mut self) {
        if let Some(e) = self.episodes.back_mut() {
            e.open = false;
        }
    }

    /// Stores one transition. Fails on wrong sizes, non-finite values, or a transition that
    /// does not continue the open episode (`obs` differs from the previous `next_obs`).
    pub fn push(&mut self, t: &Transition) -> Result<()> {
        check_len("observation", self.obs_dim, t.obs.len())?;
        check_len("next observation", self.obs_dim, t.next_obs.len())?;
        check_len("action", self.act_dim, t.action.len())?;
        check_finite("observation", t.obs)?;
        check_finite("next observation", t.next_obs)?;
        check_finite("action", t.action)?;
        check_finite("reward", &[t.reward])?;
        let continues = self.episodes.back().is_some_and(|e| e.open);
        if continues {
            let n = self.final_obs.len();
            let prev = self.final_obs.range(n - self.obs_dim..);
            if !prev.eq(t.obs.iter()) {
                return Err(Td3Error::BrokenEpisode {
                    reason: "observation differs from the open episode's last next observation"
                        .into(),
                });
            }
        }
        if self.len == self.capacity {
            self.evict_oldest();
        }
        let g = self.head + self.len as u64;
        let slot = (g % self.capacity as u64) as usize;
        if self.rew.len() < self.capacity {
            // Still filling: slots are appended in order (head is 0 until the first eviction).
            self.obs.extend_from_slice(t.obs);
            self.act.extend_from_slice(t.action);
            self.rew.push(t.reward);
        } else {
            self.obs[slot * self.obs_dim..(slot + 1) * self.obs_dim].copy_from_slice(t.obs);
            self.act[slot * self.act_dim..(slot + 1) * self.act_dim].copy_from_slice(t.action);
            self.rew[slot] = t.reward;
        }
        self.len += 1;
        let ends = t.terminated || t.truncated;
        if continues {
            // `continues` checked that a back episode exists.
            let e = self.episodes.back_mut().expect("open episode");
            e.len += 1;
            e.terminal = t.terminated;
            e.open = !ends;
            let n = self.final_obs.len();
            for (d, s) in self.final_obs.range_mut(n - self.obs_dim..).zip(t.next_obs) {
                *d = *s;
            }
        } else {
            self.episodes.push_back(Episode {
                start: g,
                len: 1,
                terminal: t.terminated,
                open: !ends,
            });
            self.final_obs.extend(t.next_obs);
        }
        Ok(())
    }

    fn evict_oldest(&mut self) {
        let last = self.episodes.len() - 1;
        // A full buffer holds at least one transition, hence one episode.
        let e = self.episodes.front_mut().expect("non-empty");
        e.start += 1;
        e.len -= 1;
        // The open last episode survives empty: the push in progress continues it.
        if e.len == 0 && !(last == 0 && e.open) {
            self.episodes.pop_front();
            self.final_obs.drain(..self.obs_dim);
        }
        self.head += 1;
        self.len -= 1;
    }

    fn slot(&self, g: u64) -> usize {
        (g % self.capacity as u64) as usize
    }
    fn obs_at(&self, g: u64) -> &[f32] {
        let s = self.slot(g);
        &self.obs[s * self.obs_dim..(s + 1) * self.obs_dim]
    }
    fn act_at(&self, g: u64) -> &[f32] {
        let s = self.slot(g);
        &self.act[s * self.act_dim..(s + 1) * self.act_dim]
    }

    /// Copies pairs `from..to` (global indices) left-aligned into `out` (already zeroed).
    fn write_pairs(&self, from: u64, to: u64, out: &mut [f32]) {
        let d = self.obs_dim + self.act_dim;
        for (k, g) in (from..to).enumerate() {
            let row = &mut out[k * d..(k + 1) * d];
            row[..self.obs_dim].copy_from_slice(self.obs_at(g));
            row[self.obs_dim..].copy_from_slice(self.act_at(g));
        }
    }

    /// Samples `batch_size` transitions uniformly (with replacement) together with their
    /// histories `h_t` and `h_{t+1}` of length up to `history_len`.
    pub fn sample_batch<R: Rng + ?Sized>(
        &self,
        batch_size: usize,
        history_len: usize,
        rng: &mut R,
    ) -> Result<Batch> {
        if self.len == 0 {
            return Err(Td3Error::EmptyBuffer);
        }
        let d = self.obs_dim + self.act_dim;
        if batch_size
            .checked_mul(history_len)
            .and_then(|x| x.checked_mul(d))
            .is_none()
        {
            return Err(Td3Error::InvalidParameter {
                field: "history_len",
                value: history_len.to_string(),
                expected: "batch_size * history_len * (obs_dim + act_dim) to fit in usize",
            });
        }
        let idx: Vec<u64> = (0..batch_size)
            .map(|_| self.head + rng.random_range(0..self.len as u64))
            .collect();
        Ok(self.gather(&idx, history_len))
    }

    /// Samples whole episodes uniformly (with replacement): `K = round(batch_size * E / N)`
    /// of them (nearest integer, halves up, at least 1) for `E` stored episodes and `N`
    /// stored transitions, so that the batch holds about `batch_size` transitions: `K`
    /// episodes of mean length `N / E`. For episodes of a fixed length `T` that is
    /// `round(batch_size / T)` episodes (batch 100, `T = 20`: 5 episodes, 100 transitions),
    /// and a partially evicted oldest episode or a short open newest one does not change it
    /// while `N` is large. Sampling episodes uniformly gives every stored transition the same
    /// expected number of appearances, as [`ReplayBuffer::sample_batch`] does. Those two
    /// episodes are used as stored.
    pub fn sample_episodes<R: Rng + ?Sized>(
        &self,
        batch_size: usize,
        rng: &mut R,
    ) -> Result<EpisodeBatch> {
        if self.len == 0 {
            return Err(Td3Error::EmptyBuffer);
        }
        // Only an open last episode can be empty (see `evict_oldest`): never sample it.
        let n_ep =
            self.episodes.len() - usize::from(self.episodes.back().is_some_and(|e| e.len == 0));
        let (b, e, n) = (batch_size as u128, n_ep as u128, self.len as u128);
        // round(b e / n) = floor((2 b e + n) / 2n); E <= N keeps it <= batch_size.
        let k = ((2 * b * e + n) / (2 * n)).max(1) as usize;
        let eps: Vec<usize> = (0..k).map(|_| rng.random_range(0..n_ep)).collect();
        Ok(self.gather_episodes(&eps))
    }

    /// Global indices of every stored transition of the given episodes (positions in the
    /// episode records), episode after episode.
    pub(crate) fn episode_transitions(&self, episodes: &[usize]) -> Vec<u64> {
        let mut idx = Vec::new();
        for &ei in episodes {
            let e = self.episodes[ei];
            idx.extend(e.start..e.start + u64::from(e.len));
        }
        idx
    }

    /// The episode batch of the given episode records (each non-empty).
    pub(crate) fn gather_episodes(&self, episodes: &[usize]) -> EpisodeBatch {
        EpisodeBatch {
            transitions: self.gather(&self.episode_transitions(episodes), 0),
            episode_len: episodes
                .iter()
                .map(|&ei| self.episodes[ei].len as usize)
                .collect(),
        }
    }

    /// Builds the batch for the given global indices (all stored).
    pub(crate) fn gather(&self, idx: &[u64], l: usize) -> Batch {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let d = od + ad;
        let b = idx.len();
        let mut batch = Batch {
            size: b,
            obs_dim: od,
            act_dim: ad,
            history_len: l,
            obs: Vec::with_capacity(b * od),
            action: Vec::with_capacity(b * ad),
            reward: Vec::with_capacity(b),
            next_obs: Vec::with_capacity(b * od),
            terminated: Vec::with_capacity(b),
            hist: vec![0.0; b * l * d],
            hist_len: Vec::with_capacity(b),
            next_hist: vec![0.0; b * l * d],
            next_hist_len: Vec::with_capacity(b),
        };
        for (k, &g) in idx.iter().enumerate() {
            // Episodes are sorted by start and cover every stored index.
            let ei = self.episodes.partition_point(|e| e.start <= g) - 1;
            let e = self.episodes[ei];
            let end = e.start + e.len as u64;
            batch.obs.extend_from_slice(self.obs_at(g));
            batch.action.extend_from_slice(self.act_at(g));
            batch.reward.push(self.rew[self.slot(g)]);
            if g + 1 < end {
                batch.next_obs.extend_from_slice(self.obs_at(g + 1));
                batch.terminated.push(0.0);
            } else {
                let f = self.final_obs.range(ei * od..(ei + 1) * od);
                batch.next_obs.extend(f);
                batch.terminated.push(if e.terminal { 1.0 } else { 0.0 });
            }
            // h_t: pairs [max(start, g - l), g); h_{t+1}: pairs [max(start, g + 1 - l), g + 1).
            let from = g.saturating_sub(l as u64).max(e.start);
            self.write_pairs(from, g, &mut batch.hist[k * l * d..(k + 1) * l * d]);
            batch.hist_len.push((g - from) as usize);
            let from2 = (g + 1).saturating_sub(l as u64).max(e.start);
            self.write_pairs(
                from2,
                g + 1,
                &mut batch.next_hist[k * l * d..(k + 1) * l * d],
            );
            batch.next_hist_len.push((g + 1 - from2) as usize);
        }
        batch
    }

    /// The whole buffer (contents, episode records, FIFO position) as named tensors:
    /// `obs` `[len, obs_dim]`, `action` `[len, act_dim]`, `reward` `[len]` in age order,
    /// and per episode `episode_start`, `episode_len` (U64), `episode_flags` (U8: bit 0
    /// terminal, bit 1 open) and `final_obs` `[episodes, obs_dim]`; sizes and position in
    /// the metadata `buffer` (JSON).
    ///
    /// # Errors
    /// Only if the tensor container refuses the shapes (it does not for a valid buffer).
    pub fn to_tensors(&self) -> Result<Tensors> {
        let mut t = Tensors::new();
        let (od, ad, n) = (self.obs_dim, self.act_dim, self.len);
        let mut obs = Vec::with_capacity(n * od);
        let mut act = Vec::with_capacity(n * ad);
        let mut rew = Vec::with_capacity(n);
        for g in self.head..self.head + n as u64 {
            obs.extend_from_slice(self.obs_at(g));
            act.extend_from_slice(self.act_at(g));
            rew.push(self.rew[self.slot(g)]);
        }
        let ne = self.episodes.len();
        let tensor_err = |e: rl_core::RlError| corrupt(e.to_string());
        t.insert_f32("obs", &[n, od], obs).map_err(tensor_err)?;
        t.insert_f32("action", &[n, ad], act).map_err(tensor_err)?;
        t.insert_f32("reward", &[n], rew).map_err(tensor_err)?;
        let col = |f: fn(&Episode) -> u64| self.episodes.iter().map(f).collect::<Vec<u64>>();
        t.insert("episode_start", &[ne], TensorData::U64(col(|e| e.start)))
            .map_err(tensor_err)?;
        t.insert(
            "episode_len",
            &[ne],
            TensorData::U64(col(|e| u64::from(e.len))),
        )
        .map_err(tensor_err)?;
        let flags = self
            .episodes
            .iter()
            .map(|e| u8::from(e.terminal) | (u8::from(e.open) << 1))
            .collect();
        t.insert("episode_flags", &[ne], TensorData::U8(flags))
            .map_err(tensor_err)?;
        t.insert_f32(
            "final_obs",
            &[ne, od],
            self.final_obs.iter().copied().collect(),
        )
        .map_err(tensor_err)?;
        t.set_json(
            "buffer",
            &BufferMeta {
                obs_dim: od,
                act_dim: ad,
                capacity: self.capacity,
                head: self.head,
                len: n,
            },
        )
        .map_err(tensor_err)?;
        Ok(t)
    }

    /// Restores a buffer written by [`ReplayBuffer::to_tensors`], validating its structure.
    ///
    /// # Errors
    /// [`Td3Error::Corrupt`] when parts are missing, of the wrong shape, or inconsistent.
    pub fn from_tensors(t: &Tensors) -> Result<Self> {
        let tensor_err = |e: rl_core::RlError| corrupt(format!("replay buffer: {e}"));
        let m: BufferMeta = t.json("buffer").map_err(tensor_err)?;
        let BufferMeta {
            obs_dim,
            act_dim,
            capacity,
            head,
            len,
        } = m;
        // Global indices stay far from overflow: `push` adds to `head` forever.
        if obs_dim == 0 || act_dim == 0 || capacity == 0 || len > capacity || head > 1 << 62 {
            return Err(corrupt("inconsistent buffer header"));
        }
        let obs = t
            .f32s("obs", Some(&[len, obs_dim]))
            .map_err(tensor_err)?
            .to_vec();
        let act = t
            .f32s("action", Some(&[len, act_dim]))
            .map_err(tensor_err)?
            .to_vec();
        let rew = t.f32s("reward", Some(&[len])).map_err(tensor_err)?.to_vec();
        let starts = t.u64s("episode_start", None).map_err(tensor_err)?;
        let n_ep = starts.len();
        let lens = t.u64s("episode_len", Some(&[n_ep])).map_err(tensor_err)?;
        let flags = t.u8s("episode_flags", Some(&[n_ep])).map_err(tensor_err)?;
        let finals = t
            .f32s("final_obs", Some(&[n_ep, obs_dim]))
            .map_err(tensor_err)?;
        let mut buf = Self::new(obs_dim, act_dim, capacity.min(len.max(1)))?;
        // The real capacity is reserved below, once the data it must hold is checked.
        buf.capacity = capacity;
        buf.head = head;
        buf.len = len;
        let mut expect_start = head;
        for i in 0..n_ep {
            let (start, flags) = (starts[i], flags[i]);
            let elen = u32::try_from(lens[i]).map_err(|_| corrupt("episode too long"))?;
            let e = Episode {
                start,
                len: elen,
                terminal: flags & 1 != 0,
                open: flags & 2 != 0,
            };
            let last = i + 1 == n_ep;
            if start != expect_start || flags > 3 || (elen == 0 && !(last && e.open)) {
                return Err(corrupt(
                    "episode records do not tile the stored transitions",
                ));
            }
            if e.open && !last {
                return Err(corrupt("only the last episode may be open"));
            }
            expect_start = expect_start
                .checked_add(elen as u64)
                .ok_or_else(|| corrupt("episode lengths overflow"))?;
            buf.episodes.push_back(e);
            buf.final_obs
                .extend(&finals[i * obs_dim..(i + 1) * obs_dim]);
        }
        if expect_start != head + len as u64 {
            return Err(corrupt(
                "episode records do not cover the stored transitions",
            ));
        }
        // Lay the transitions out in ring order so slot = global % capacity holds.
        let mut ring_obs = reserve(capacity.checked_mul(obs_dim))?;
        let mut ring_act = reserve(capacity.checked_mul(act_dim))?;
        let mut ring_rew = reserve(Some(capacity))?;
        if len == capacity {
            let first = (head % capacity as u64) as usize;
            // Slot s holds transition k with (head + k) % cap = s, i.e. k = (s - first) mod cap.
            for s in 0..capacity {
                let k = (s + capacity - first) % capacity;
                ring_obs.extend_from_slice(&obs[k * obs_dim..(k + 1) * obs_dim]);
                ring_act.extend_from_slice(&act[k * act_dim..(k + 1) * act_dim]);
                ring_rew.push(rew[k]);
            }
        } else if head == 0 {
            ring_obs = obs;
            ring_act = act;
            ring_rew = rew;
            ring_obs.reserve_exact(capacity * obs_dim - ring_obs.len());
            ring_act.reserve_exact(capacity * act_dim - ring_act.len());
            ring_rew.reserve_exact(capacity - ring_rew.len());
        } else {
            // A partially filled buffer that already evicted cannot be produced by `push`.
            return Err(corrupt("buffer evicted before it was full"));
        }
        buf.obs = ring_obs;
        buf.act = ring_act;
        buf.rew = ring_rew;
        Ok(buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Pushes episodes of the given (length, terminated?) shapes, ending each by termination
    /// or else truncation. Observations count up within an episode (`next_obs = obs + 1`),
    /// action = 10 * obs, reward = obs; each episode starts 100 higher than the last ended, so
    /// no value repeats. Returns (obs value, episode number) per pushed transition.
    fn fill(buf: &mut ReplayBuffer, episodes: &[(usize, bool)]) -> Vec<(f32, usize)> {
        let mut out = vec![];
        let mut v = 0.0f32;
        for (ei, &(n, term)) in episodes.iter().enumerate() {
            for k in 0..n {
                let last = k + 1 == n;
                buf.push(&Transition {
                    obs: &[v],
                    action: &[10.0 * v],
                    reward: v,
                    next_obs: &[v + 1.0],
                    terminated: last && term,
                    truncated: last && !term,
                })
                .unwrap();
                out.push((v, ei));
                v += 1.0;
            }
            v += 100.0; // a jump: episodes are not continuous in value
        }
        out
    }

    /// The reference: histories computed from the list of retained transitions.
    fn check_all(buf: &ReplayBuffer, log: &[(f32, usize)], episodes: &[(usize, bool)], l: usize) {
        let retained = &log[log.len() - buf.len()..];
        let idx: Vec<u64> = (buf.head..buf.head + buf.len as u64).collect();
        let b = buf.gather(&idx, l);
        for (k, &(v, ei)) in retained.iter().enumerate() {
            assert_eq!(b.obs[k], v);
            assert_eq!(b.action[k], 10.0 * v);
            assert_eq!(b.reward[k], v);
            assert_eq!(b.next_obs[k], v + 1.0);
            let pos = log.len() - buf.len() + k;
            let is_last = log.get(pos + 1).is_none_or(|n| n.1 != ei);
            let term = is_last && episodes[ei].1;
            assert_eq!(b.terminated[k], if term { 1.0 } else { 0.0 }, "k={k}");
            // Same-episode retained predecessors, most recent l.
            let prev: Vec<f32> = retained[..k]
                .iter()
                .filter(|x| x.1 == ei)
                .map(|x| x.0)
                .collect();
            let h: Vec<f32> = prev[prev.len().saturating_sub(l)..].to_vec();
            assert_eq!(b.hist_len[k], h.len());
            let mut with_cur = prev.clone();
            with_cur.push(v);
            let h2: Vec<f32> = with_cur[with_cur.len().saturating_sub(l)..].to_vec();
            assert_eq!(b.next_hist_len[k], h2.len());
            for (row, (hs, hl)) in [(&b.hist, &h), (&b.next_hist, &h2)].into_iter().enumerate() {
                let w = &hs[k * l * 2..(k + 1) * l * 2];
                for j in 0..l {
                    let (eo, ea) = hl.get(j).map_or((0.0, 0.0), |&x| (x, 10.0 * x));
                    assert_eq!((w[2 * j], w[2 * j + 1]), (eo, ea), "k={k} row={row} j={j}");
                }
            }
        }
    }

    #[test]
    fn windows_exhaustive_small_cases() {
        let shapes: Vec<Vec<(usize, bool)>> = vec![
            vec![(1, true)],
            vec![(3, false), (2, true)],
            vec![(4, true), (1, false), (5, false), (2, true)],
            vec![(6, false), (6, false)],
        ];
        for eps in &shapes {
            let total: usize = eps.iter().map(|e| e.0).sum();
            for cap in 1..=total + 2 {
                for l in 0..=4 {
                    let mut buf = ReplayBuffer::new(1, 1, cap).unwrap();
                    let log = fill(&mut buf, eps);
                    assert_eq!(buf.len(), total.min(cap));
                    check_all(&buf, &log, eps, l);
                    let back = ReplayBuffer::from_tensors(&buf.to_tensors().unwrap()).unwrap();
                    assert_eq!(back.gather(&[buf.head], l), buf.gather(&[buf.head], l));
                }
            }
        }
    }

    /// Episode batches hold whole stored episodes, in time order, with the transition data
    /// the window path gathers; their number is `round(batch_size * E / N)`.
    #[test]
    fn sample_episodes_draws_whole_stored_episodes() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        assert!(matches!(
            ReplayBuffer::new(1, 1, 4)
                .unwrap()
                .sample_episodes(8, &mut rng),
            Err(Td3Error::EmptyBuffer)
        ));
        // 9 stored of 10 pushed: the first episode keeps 3 of its 4 transitions.
        let mut buf = ReplayBuffer::new(1, 1, 9).unwrap();
        let log = fill(&mut buf, &[(4, true), (2, false), (3, false), (1, true)]);
        let stored = [3usize, 2, 3, 1];
        let mut seen = [0usize; 4];
        for batch_size in [1, 5, 9, 20] {
            let eb = buf.sample_episodes(batch_size, &mut rng).unwrap();
            // E = 4 episodes over N = 9 transitions: 4/9, 20/9, 36/9, 80/9 round to
            // 0 (then 1), 2, 4, 9.
            let want = [(1, 1), (5, 2), (9, 4), (20, 9)];
            assert!(want.contains(&(batch_size, eb.episode_len.len())));
            assert_eq!(eb.transitions.size, eb.episode_len.iter().sum::<usize>());
            assert_eq!(eb.transitions.history_len, 0);
            assert!(eb.transitions.hist.is_empty() && eb.transitions.next_hist.is_empty());
            let mut row = 0;
            for &len in &eb.episode_len {
                let first = eb.transitions.obs[row];
                let k = log.iter().position(|x| x.0 == first).unwrap();
                let ei = log[k].1;
                assert_eq!(len, stored[ei]);
                seen[ei] += 1;
                // The episode's first stored transition, then the following ones.
                let start = log.len() - buf.len();
                assert!(k == start || log[k - 1].1 != ei);
                let idx: Vec<u64> = (k..k + len).map(|g| g as u64).collect();
                let want = buf.gather(&idx, 0);
                let rows = row..row + len;
                assert_eq!(&eb.transitions.obs[rows.clone()], &want.obs[..]);
                assert_eq!(&eb.transitions.next_obs[rows.clone()], &want.next_obs[..]);
                assert_eq!(
                    &eb.transitions.terminated[rows.clone()],
                    &want.terminated[..]
                );
                assert_eq!(&eb.transitions.reward[rows], &want.reward[..]);
                row += len;
            }
        }
        assert!(seen.iter().all(|&n| n > 0), "{seen:?}");
    }

    #[test]
    fn truncation_is_a_boundary_but_not_terminal() {
        let mut buf = ReplayBuffer::new(1, 1, 10).unwrap();
        let log = fill(&mut buf, &[(2, false), (2, true)]);
        let b = buf.gather(&[1, 2], 3);
        assert_eq!(b.terminated, vec![0.0, 0.0]); // index 1 was truncated
        assert_eq!(b.hist_len[1], 0); // the second episode starts fresh
        assert_eq!(b.next_hist_len[1], 1);
        assert_eq!(b.next_hist[6], log[2].0); // h_{t+1} holds (o_t, a_t)
        assert_eq!(buf.gather(&[3], 3).terminated, vec![1.0]);
    }

    #[test]
    fn bad_input_and_broken_episodes_are_errors() {
        let mut buf = ReplayBuffer::new(2, 1, 4).unwrap();
        let t = |o: &'static [f32], n: &'static [f32]| Transition {
            obs: o,
            action: &[0.0],
            reward: 0.0,
            next_obs: n,
            terminated: false,
            truncated: false,
        };
        assert!(matches!(
            buf.push(&t(&[1.0], &[1.0, 2.0])),
            Err(Td3Error::DimensionMismatch { .. })
        ));
        assert!(matches!(
            buf.push(&t(&[f32::NAN, 1.0], &[1.0, 2.0])),
            Err(Td3Error::NonFinite { .. })
        ));
        let mut bad_r = t(&[0.0, 0.0], &[1.0, 2.0]);
        bad_r.reward = f32::INFINITY;
        assert!(matches!(
            buf.push(&bad_r),
            Err(Td3Error::NonFinite { what: "reward", .. })
        ));
        buf.push(&t(&[0.0, 0.0], &[1.0, 2.0])).unwrap();
        assert!(matches!(
            buf.push(&t(&[9.0, 9.0], &[1.0, 2.0])),
            Err(Td3Error::BrokenEpisode { .. })
        ));
        buf.end_episode();
        buf.push(&t(&[9.0, 9.0], &[1.0, 2.0])).unwrap();
        assert_eq!(buf.num_episodes(), 2);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(
            ReplayBuffer::new(1, 1, 1)
                .unwrap()
                .sample_batch(4, 2, &mut rng)
                .is_err()
        );
        assert!(ReplayBuffer::new(0, 1, 1).is_err());
        assert!(ReplayBuffer::new(1 << 20, 1, usize::MAX / 2).is_err());
        assert!(buf.sample_batch(usize::MAX / 2, 4, &mut rng).is_err());
    }

    #[test]
    fn tensors_roundtrip_and_inconsistent_parts_are_refused() {
        let mut buf = ReplayBuffer::new(1, 1, 7).unwrap();
        fill(&mut buf, &[(4, true), (5, false), (3, false)]);
        let t = buf.to_tensors().unwrap();
        let back = ReplayBuffer::from_tensors(&t).unwrap();
        assert_eq!(back, buf);
        // Through a file too (the digest guards the bytes; see rl-core).
        let file = Tensors::from_bytes(&t.to_bytes().unwrap()).unwrap();
        assert_eq!(ReplayBuffer::from_tensors(&file).unwrap(), buf);
        let mut r1 = ChaCha8Rng::seed_from_u64(3);
        let mut r2 = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(
            buf.sample_batch(16, 3, &mut r1).unwrap(),
            back.sample_batch(16, 3, &mut r2).unwrap()
        );
        let meta = t.meta("buffer").unwrap().to_owned();
        let with_meta = |m: &str| {
            let mut bad = t.clone();
            bad.set_meta("buffer", m);
            ReplayBuffer::from_tensors(&bad)
        };
        assert!(with_meta(&meta.replace("\"head\":5", "\"head\":6")).is_err());
        assert!(with_meta(&meta.replace("\"capacity\":7", "\"capacity\":3")).is_err());
        assert!(with_meta("{}").is_err());
        let mut bad = t.clone();
        bad.insert("episode_start", &[3], TensorData::U64(vec![5, 9, 13]))
            .unwrap();
        assert!(ReplayBuffer::from_tensors(&bad).is_err());
        let mut bad = t.clone();
        bad.insert("episode_flags", &[3], TensorData::U8(vec![1, 2, 2]))
            .unwrap();
        assert!(
            ReplayBuffer::from_tensors(&bad).is_err(),
            "an open episode that is not the last"
        );
        let mut bad = t.clone();
        bad.insert_f32("obs", &[6, 1], vec![0.0; 6]).unwrap();
        assert!(ReplayBuffer::from_tensors(&bad).is_err());
    }

    #[test]
    fn memory_is_compact() {
        let n = 100_000;
        let mut buf = ReplayBuffer::new(2, 1, n).unwrap();
        let mut o = [0.0f32, 0.0];
        for i in 0..n + 500 {
            let next = [o[0] + 1.0, 0.0];
            let end = i % 20 == 19;
            buf.push(&Transition {
                obs: &o,
                action: &[0.5],
                reward: 1.0,
                next_obs: &next,
                terminated: false,
                truncated: end,
            })
            .unwrap();
            o = if end { [0.0, 0.0] } else { next };
        }
        let ratio = buf.memory_bytes() as f64 / (n * buf.raw_transition_bytes()) as f64;
        assert!(ratio <= 1.5, "ratio {ratio}");
    }

    #[test]
    fn history_window() {
        let mut h = History::new(1, 1, 3);
        assert!(h.is_empty());
        for v in 0..5 {
            h.push(&[v as f32], &[-(v as f32)]).unwrap();
        }
        assert_eq!(h.len(), 3);
        let mut out = vec![9.0; 8];
        assert_eq!(h.write_window(4, &mut out), 3);
        assert_eq!(out, vec![2.0, -2.0, 3.0, -3.0, 4.0, -4.0, 0.0, 0.0]);
        assert_eq!(h.write_window(2, &mut out[..4]), 2);
        assert_eq!(&out[..4], &[3.0, -3.0, 4.0, -4.0]);
        assert!(h.push(&[1.0, 2.0], &[0.0]).is_err());
        h.clear();
        assert_eq!(h.len(), 0);
    }
}
